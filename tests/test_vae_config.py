"""Hydra: the VAE experiments, every Table 4 ablation row and the sweep compose and run (fast_dev_run)."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from gcrafter.cli.sweep_summary import main as sweep_summary
from gcrafter.models import PointMapVAE
from tests.vae_fixtures import ABLATION_ROWS, build_tiny_shards, compose_vae, quick_overrides
from train import train

ROWS = {  # Table 4: representation, L_ms, temporal layers, latent alignment
    "r1_cuboid": ("cuboid", True, False, True),
    "r2_decoupled": ("decoupled", True, False, True),
    "r3_no_ms": ("decoupled", False, False, True),
    "r4_full": ("decoupled", True, True, True),
    "r5_no_alignment": ("decoupled", True, True, False),
}


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return build_tiny_shards(tmp_path_factory.mktemp("vae_shards"))


@pytest.mark.parametrize("preset", ["full", "quickstart"])
def test_stage_nodes_and_models(preset, tmp_path):
    s1 = compose_vae(["+experiment=vae_stage1", f"preset={preset}", f"paths.root_dir={tmp_path}"])
    s2 = compose_vae(["+experiment=vae_stage2", f"preset={preset}", f"paths.root_dir={tmp_path}"])
    assert (s1.stage.max_steps, s1.stage.batch_size, list(s1.stage.frames)) == (40000, 64, [1, 1])
    assert (s2.stage.max_steps, s2.stage.batch_size, list(s2.stage.frames)) == (20000, 8, [1, 8])
    assert s2.stage.previous == "vae_stage1" and s1.stage.previous is None
    assert s1.model._target_.endswith("VAEStage1Task") and s2.model._target_.endswith("VAEStage2Task")
    assert s1.model.optimizer._partial_ and s1.model.optimizer.lr == 1e-4
    # 8 full-size images (or one 8-frame clip) per GPU need checkpointing to fit (benchmarks/train_memory.py)
    assert s1.model.gradient_checkpointing is True and s2.model.gradient_checkpointing is True
    want = "tiny" if preset == "quickstart" else "released"
    pmap_vae = OmegaConf.create(instantiate(s1.pmap_vae))  # tiny: gcrafter.models.tiny through _target_
    assert pmap_vae.enc_block_out_channels == ([32, 64] if want == "tiny" else [128, 256, 512, 512])
    if preset == "quickstart":
        assert s1.data.batch_size == s1.stage.quickstart.batch_size
        assert list(s2.data.num_frames) == list(s2.stage.quickstart.frames)
    else:
        assert s1.data.batch_size == 64 and list(s2.data.num_frames) == [1, 8]


@pytest.mark.parametrize("row", ABLATION_ROWS)
def test_ablation_rows_compose(row, tmp_path):
    cfg = compose_vae(["+experiment=vae_stage1", "preset=quickstart", f"+vae_ablation={row}", f"paths.root_dir={tmp_path}"])
    m = cfg.model
    assert (m.representation, m.use_ms, m.temporal, m.latent_alignment) == ROWS[row]
    assert cfg.vae_ablation_name == row
    assert cfg.data.representation == m.representation
    assert "in_channels" not in instantiate(cfg.pmap_vae)  # the task takes the channels from the representation


@pytest.mark.parametrize("representation", ["decoupled", "cuboid"])
def test_point_map_vae_channels_follow_the_representation(representation, tmp_path):
    """One home for representation -> channels: a row sets model.representation only, the VAE follows."""
    from gcrafter.models import representation_channels

    cfg = compose_vae(["+experiment=vae_stage1", "preset=quickstart", f"model.representation={representation}",
                       f"paths.root_dir={tmp_path}"])
    task = instantiate(cfg.model)
    want = representation_channels(representation)
    assert task.pmap_vae.config.in_channels == want["in_channels"]
    assert tuple(task.pmap_vae.config.out_channels) == want["out_channels"]
    wrong = {"decoupled": 5, "cuboid": 4}[representation]  # given and contradicting: refused, naming the key
    from hydra.errors import InstantiationException

    with pytest.raises(InstantiationException, match="in_channels=.*do not fit model.representation"):
        instantiate(cfg.model, pmap_vae={**instantiate(cfg.pmap_vae), "in_channels": wrong})


def test_sweep_lists_the_five_rows(tmp_path):
    cfg = compose_vae(["+experiment=vae_stage1", "+sweep=vae_ablation", f"paths.root_dir={tmp_path}"])
    assert cfg.hydra.sweeper.params["+vae_ablation"].split(",") == list(ABLATION_ROWS)
    assert OmegaConf.to_container(cfg.hydra.sweep, resolve=False)["subdir"] == "${vae_ablation_name}"
    s2 = compose_vae(["+experiment=vae_stage2", "+sweep=vae_ablation_stage2", f"sweep_from={tmp_path}/ms",
                      "+vae_ablation=r4_full", f"paths.root_dir={tmp_path}"])
    assert s2.init_from == f"{tmp_path}/ms/r4_full"


@pytest.mark.parametrize("row", ABLATION_ROWS)
def test_ablation_rows_fast_dev_run(row, shards, tmp_path):
    cfg = compose_vae(["+experiment=vae_stage1", f"+vae_ablation={row}", *quick_overrides(tmp_path, shards)], False)
    metrics = train(cfg)
    assert "train/loss" in metrics and "val/rel_p" in metrics
    assert ("train/identity" in metrics) == ROWS[row][3]
    assert ("train/ms" in metrics) == ROWS[row][1]
    export = Path(tmp_path) / "run" / "export" / "point_map_vae"
    assert json.loads((export / "config.json").read_text())["in_channels"] == (5 if row == "r1_cuboid" else 4)


def _task_from(ckpt: dict):
    from gcrafter.tasks.vae import VAEStage1Task

    hp = {k: v for k, v in ckpt["hyper_parameters"].items() if k not in ("optimizer", "scheduler", "init_from")}
    return VAEStage1Task(optimizer=functools.partial(torch.optim.AdamW, lr=1e-4), **hp)


def _short(tmp_path, shards, steps: int, *extra: str) -> list[str]:
    """Quickstart on the test shards without fast_dev_run: a few steps, validation every 2 (run.json written)."""
    over = [o for o in quick_overrides(tmp_path, shards) if "fast_dev_run" not in o and "paths.run_dir" not in o]
    return [*over, f"stage.quickstart.max_steps={steps}", "stage.quickstart.val_every=2",
            "trainer.log_every_n_steps=1", *extra]


def test_short_quickstart_chain_finds_stage1_automatically(shards, tmp_path):
    """Stage 1 for 2 steps, then stage 2 with init_from=auto: the newest finished quickstart vae_stage1 run."""
    s1_dir = tmp_path / "outputs" / "vae_stage1" / "run"
    m1 = train(compose_vae(["+experiment=vae_stage1", *_short(tmp_path, shards, 2, f"paths.run_dir={s1_dir}")], False))
    assert {"val/rel_p", "val/rel_p_first", "train/grad_norm"} <= set(m1)  # lr, frames/s: Lightning's monitors
    assert json.loads((s1_dir / "run.json").read_text())["status"] == "finished"
    ckpt = torch.load(s1_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert not any(k.startswith("svd_vae.") for k in ckpt["state_dict"])  # the frozen SVD VAE is not stored
    assert all(isinstance(v, (str, int, float, bool, list, dict, type(None))) for v in ckpt["hyper_parameters"].values())
    task = _task_from(ckpt)
    task.on_load_checkpoint(ckpt)
    task.load_state_dict(ckpt["state_dict"], strict=True)
    s2_dir = tmp_path / "outputs" / "vae_stage2" / "run"
    cfg = compose_vae(["+experiment=vae_stage2", *_short(tmp_path, shards, 2, f"paths.run_dir={s2_dir}",
                                                          "stage.quickstart.frames=[2,3]")], False)
    assert cfg.init_from == "auto"
    m2 = train(cfg)
    assert "val/rel_p" in m2 and "train/identity" not in m2
    info = json.loads((s2_dir / "run.json").read_text())
    assert info["init_from"] == str(s1_dir / "export")
    assert (s2_dir / "export" / "point_map_vae" / "config.json").is_file()


@pytest.mark.slow
def test_quickstart_stages_end_to_end(tmp_path):
    """The documented quickstart: both stages with their quickstart sizes on the built-in synthetic shards."""
    s1 = train(compose_vae(["+experiment=vae_stage1", "preset=quickstart", f"paths.root_dir={tmp_path}",
                            f"paths.run_dir={tmp_path}/outputs/vae_stage1/run"], False))
    assert s1["val/rel_p"] < s1["val/rel_p_first"], s1
    s2 = train(compose_vae(["+experiment=vae_stage2", "preset=quickstart", f"paths.root_dir={tmp_path}",
                            f"paths.run_dir={tmp_path}/outputs/vae_stage2/run"], False))
    # stage 2 trains only the decoder's temporal layers (their side taps start at zero, i.e. at the per-frame
    # decoder): 40 quickstart steps keep the per-frame quality (the first value is measured before training)
    assert s2["val/rel_p"] < 1.1 * s2["val/rel_p_first"] and "train/identity" not in s2, s2
    info = json.loads((tmp_path / "outputs" / "vae_stage2" / "run" / "run.json").read_text())
    assert info["status"] == "finished" and info["init_from"].endswith("vae_stage1/run/export")
    v1, v2 = (PointMapVAE.from_pretrained(tmp_path / "outputs" / s / "run" / "export" / "point_map_vae")
              for s in ("vae_stage1", "vae_stage2"))
    temporal = {name for name, _ in v2.temporal_parameters()}
    before, after = v1.state_dict(), v2.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in temporal)  # the temporal layers trained
    assert all(torch.equal(before[k], after[k]) for k in after if k not in temporal)  # nothing else moved


def test_sweep_summary_gathers_runs(tmp_path, capsys):
    for i, row in enumerate(("r1_cuboid", "r4_full")):
        run = tmp_path / row
        run.mkdir()
        (run / "run.json").write_text(json.dumps({
            "stage": "vae_stage1", "status": "finished", "global_step": 10,
            "metrics": {"val/rel_p": 0.05 + i, "val/delta_p": 0.9, "val/rel_d": 0.04, "val/delta_d": 0.95}}))
        (run / "config.yaml").write_text(OmegaConf.to_yaml({"vae_ablation_name": row, "model": {
            "representation": "cuboid" if i == 0 else "decoupled", "use_ms": True, "temporal": bool(i),
            "latent_alignment": True}}))
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "run.json").write_text("{not json")
    assert sweep_summary([str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "| r1_cuboid | vae_stage1 | cuboid | yes | no | yes | 5.00 | 90.0 | 4.00 | 95.0 | finished |" in out.out
    assert "broken" in out.err
    rows = (tmp_path / "summary.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("run,stage,row,representation")
    (tmp_path / "empty").mkdir()
    assert sweep_summary([str(tmp_path / "empty")]) == 1
