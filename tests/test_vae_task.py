"""VAE stage 1/2 tasks: frozen parts, gradient flow per stage, bad-batch guard, export/load, fast_dev_run."""

from __future__ import annotations

import functools

import lightning as L
import pytest
import torch

from gcrafter.models import PointMapVAE, representation_channels
from gcrafter.tasks.vae import VAEStage1Task, VAEStage2Task
from gcrafter.tasks.visualize import PointMapVisualizer, visual_grid
from tests.vae_fixtures import TINY_PMAP_VAE, TINY_SVD, TinyVAEDataModule, compact_batch, train_batch

ADAMW = functools.partial(torch.optim.AdamW, lr=1e-4)


def _task(cls=VAEStage1Task, **kw):
    torch.manual_seed(0)
    return cls(svd=TINY_SVD, pmap_vae=TINY_PMAP_VAE, optimizer=ADAMW, **kw)


def _grads(task, batch) -> set[str]:
    task.zero_grad()
    loss, _, _ = task.step(batch, "train")
    loss.backward()
    return {n for n, p in task.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}


def test_latent_equals_svd_mean_at_init():
    task = _task()
    batch = train_batch(B=1, T=1, H=16, W=32)
    out = task(batch["targets"])
    disp3 = batch["targets"]["disp"].flatten(0, 1)[:, None].expand(-1, 3, -1, -1)
    with torch.no_grad():
        mean = task.svd_vae.encode(disp3).latent_dist.mean
    torch.testing.assert_close(out["z"], mean)


def test_stage1_trains_the_whole_point_map_vae_and_never_the_svd_vae():
    task = _task()
    got = _grads(task, train_batch(B=1, T=1, H=16, W=32))
    assert not any(n.startswith("svd_vae.") for n in got)
    assert all(not p.requires_grad for p in task.svd_vae.parameters())
    assert any(n.startswith("pmap_vae.encoder.") for n in got)  # through L_identity and the decoder
    assert any("out_blocks.2" in n for n in got) and any("time_conv_outs" in n for n in got)
    trainable = {id(p) for p in task.trainable_parameters()}
    assert trainable == {id(p) for p in task.pmap_vae.parameters()}


def test_stage1_without_temporal_layers_freezes_them():
    task = _task(temporal=False)
    got = _grads(task, train_batch(B=1, T=1, H=16, W=32))
    assert not any(m in n for n in got for m in ("temporal_res_block", "time_mixer", "time_conv_outs"))
    assert not task.pmap_vae.temporal_layers_enabled()


def test_stage2_trains_only_the_decoder_temporal_layers(tmp_path):
    _task().export(tmp_path)
    task = _task(VAEStage2Task, init_from=str(tmp_path))
    assert not task.use_identity  # the frozen encoder makes L_identity constant
    got = _grads(task, train_batch(B=1, T=3, H=16, W=32))
    assert got, "no gradient at all"
    assert all(n.startswith("pmap_vae.decoder.") for n in got)
    assert all(any(m in n for m in ("temporal_res_block", "time_mixer", "time_conv_outs")) for n in got)
    assert {id(p) for p in task.trainable_parameters()} == {id(p) for _, p in task.pmap_vae.temporal_parameters()}


def test_stage2_refuses_missing_or_non_temporal_stage1(tmp_path):
    with pytest.raises(ValueError, match="init_from"):
        _task(VAEStage2Task)
    _task(temporal=False).export(tmp_path)
    with pytest.raises(ValueError, match="temporal=false"):
        _task(VAEStage2Task, init_from=str(tmp_path))
    with pytest.raises(FileNotFoundError, match="point_map_vae"):
        _task(VAEStage2Task, init_from=str(tmp_path / "nothing"))


def test_representation_must_match_the_network_config():
    with pytest.raises(ValueError, match="representation='cuboid'"):
        _task(representation="cuboid")
    task = VAEStage1Task(svd=TINY_SVD, pmap_vae={**TINY_PMAP_VAE, **representation_channels("cuboid")},
                         optimizer=ADAMW, representation="cuboid")
    batch = train_batch("decoupled", B=1, T=1, H=16, W=32)  # the task recomputes cuboid targets
    loss, metrics, out = task.step(batch, "train")
    assert out["pred_pmap"].shape[2] == 3 and torch.isfinite(loss)


def test_export_is_the_released_layout_and_reloads(tmp_path):
    task = _task()
    path = task.export(tmp_path)
    assert (path / "config.json").is_file() and (path / "diffusion_pytorch_model.safetensors").is_file()
    loaded = PointMapVAE.from_pretrained(path)
    assert all(torch.equal(a, b) for a, b in zip(task.pmap_vae.state_dict().values(), loaded.state_dict().values()))
    assert all(isinstance(v, (str, int, float, bool, list, dict, type(None))) for v in task.hparams.values())


class _Trainer:
    world_size = 1
    global_step = 0


def test_non_finite_batches_are_skipped_counted_and_limited():
    task = _task(max_skipped_batches=1)
    task.log = lambda *a, **k: None  # no trainer attached
    task.log_dict = lambda *a, **k: None
    task._trainer = _Trainer()
    batch = compact_batch(B=1, T=1, H=16, W=32)
    bad = {**batch, "K": batch["K"] * float("nan")}
    assert task.training_step(bad, 0) is None
    assert task.skipped_batches == 1
    with pytest.raises(RuntimeError, match="max_skipped_batches=1"):
        task.training_step(bad, 1)


def _fit(task, dm, tmp_path, **kw):
    trainer = L.Trainer(accelerator="cpu", max_steps=1, limit_val_batches=1, val_check_interval=1,
                        num_sanity_val_steps=0, logger=L.pytorch.loggers.TensorBoardLogger(tmp_path),
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        callbacks=[PointMapVisualizer(every_n_steps=1)], **kw)
    trainer.fit(task, datamodule=dm)
    return trainer


def test_fast_dev_run_both_stages_and_visuals(tmp_path):
    task = _task()
    trainer = _fit(task, TinyVAEDataModule(batch_size=2, frames=1, height=16, width=32), tmp_path / "s1")
    assert {"train/loss", "train/identity", "val/rel_p", "val/delta_p", "val/rel_d", "val/delta_d"} <= set(
        trainer.callback_metrics
    )
    assert list((tmp_path / "s1").rglob("events.out.tfevents*"))
    assert visual_grid(task.latest_visuals).shape == (3, 16, 4 * 32)
    task.export(tmp_path / "export")
    stage2 = _task(VAEStage2Task, init_from=str(tmp_path / "export"))
    before = {n: p.clone() for n, p in stage2.pmap_vae.named_parameters()}
    trainer = _fit(stage2, TinyVAEDataModule(batch_size=1, frames=3, height=16, width=32), tmp_path / "s2")
    changed = {n for n, p in stage2.pmap_vae.named_parameters() if not torch.equal(p, before[n])}
    assert changed and all(any(m in n for m in ("temporal_res_block", "time_mixer", "time_conv_outs")) for n in changed)
    assert "train/identity" not in trainer.callback_metrics
