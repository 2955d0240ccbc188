"""Validation on a benchmark subset during training: clip loading (K from the GT point map, resize, batch
contract), scoring and logging (stub task, tiny VAE under Trainer.fit), the config switch and its errors."""

from __future__ import annotations

import functools
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from lightning.pytorch.loggers import TensorBoardLogger
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch.utils.data import DataLoader

from data_prep.benchmarks.common import BenchmarkBuilder, Clip, GTFrame, fill_invalid
from data_prep.benchmarks.writer import build_benchmark
from gcrafter.config_checks import ConfigError, validate_config
from gcrafter.data.resample import crop_intrinsics_np, zoom_crop
from gcrafter.eval import read_filename_list
from gcrafter.tasks.benchmark_clips import BenchmarkConfigError, load_clip, output_crop
from gcrafter.tasks.benchmark_validation import BenchmarkValidation
from tests.eval_fixtures import grid, plane_depth, rgb_image
from tests.vae_fixtures import TINY_PMAP_VAE, TINY_SVD, compose_vae, train_batch

RAW_H, RAW_W, CROP = 72, 136, (64, 128)  # the builder's centre crop starts at row 4, column 4
FRAMES = 8


def raw_K(t: int) -> tuple[float, float, float, float]:
    """Intrinsics of raw frame ``t`` (pixels of the 72x136 frame before the centre crop)."""
    return (100.0 + 5 * t, 98.0 + 4 * t, 70.3, 35.6)


def stored_K(t: int) -> np.ndarray:
    """``K`` of the stored (centre-cropped) frame: the principal point moves with the crop."""
    fx, fy, cx, cy = raw_K(t)
    return np.array([fx, fy, cx - 4, cy - 4])


class TinySintel(BenchmarkBuilder):
    """An analytic scene (tilted plane, a nearer box, a hole) written by the project's benchmark writer."""

    name, layout, crop = "sintel", "(in memory)", CROP

    def __init__(self, seqs: dict[str, int]):
        super().__init__(Path("."))
        self.seqs = seqs

    def check_layout(self) -> None:
        return None

    def clips(self) -> list[Clip]:
        return [Clip(seq, list(range(n))) for seq, n in self.seqs.items()]

    def load_frame(self, clip: Clip, t: int) -> GTFrame:
        K = raw_K(t)
        u, v = grid(RAW_H, RAW_W)
        z = plane_depth(u, v, K, z0=3.0 + 0.1 * t)
        z[30:50, 50:80] *= 0.6  # a box in front of the plane
        invalid = np.zeros_like(z, dtype=bool)
        invalid[10:20, 10 + t : 30 + t] = True
        depth, disp, valid = fill_invalid(z, invalid)
        return GTFrame(rgb_image(RAW_H, RAW_W, t), depth, disp, valid, K, source=f"{clip.seq}/{t}")


def make_bench(root: Path, seqs: dict[str, int]) -> Path:
    report = build_benchmark(TinySintel(seqs), root, progress=False)
    assert not report.failed, report.failed
    return root


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> Path:
    return make_bench(tmp_path_factory.mktemp("bench"), {"alley": FRAMES, "bamboo": FRAMES})


def _clip(bench: Path, size=None, frames=FRAMES):
    entry = read_filename_list(bench / "sintel")[0]
    return load_clip(bench / "sintel", entry, "sintel", frames, size)


# -- loading ------------------------------------------------------------------------------------------


def test_intrinsics_from_the_gt_point_map_and_the_batch_contract(bench):
    clip = _clip(bench)
    b = clip.batch
    assert b["rgb"].dtype == torch.uint8 and b["rgb"].shape == (1, FRAMES, 3, *CROP)
    assert b["depth"].dtype == torch.float32 and b["depth"].shape == (1, FRAMES, *CROP)
    assert b["mask"].dtype == torch.bool and b["K"].dtype == torch.float32 and b["K"].shape == (1, FRAMES, 4)
    assert b["key"] == ["sintel/alley/00000_00008"]
    want = np.stack([stored_K(t) for t in range(FRAMES)])  # [T, 4]
    np.testing.assert_allclose(b["K"][0].numpy(), want, rtol=1e-4, atol=0.01)
    depth, mask = b["depth"][0].float(), b["mask"][0]
    assert abs(float(depth[mask].mean()) - 1.0) < 1e-3 and bool((depth[~mask] == 0).all())
    for t in range(FRAMES):  # the hole (raw rows 10-19, columns 10+t-29+t) is invalid, the rest valid
        assert not bool(mask[t, 6:16, 6 + t : 26 + t].any()) and int((~mask[t]).sum()) == 10 * 20
    assert clip.gt.point_map.shape == (FRAMES, *CROP, 3) and torch.equal(clip.gt.valid_mask, mask)


def test_resize_follows_k_exactly(bench):
    clip = _clip(bench, size=(128, 256), frames=2)
    want = crop_intrinsics_np(np.stack([stored_K(t) for t in range(2)]), zoom_crop(*CROP, 128, 256))
    np.testing.assert_allclose(clip.batch["K"][0].numpy(), want, rtol=1e-4, atol=0.01)
    assert clip.batch["rgb"].shape == (1, 2, 3, 128, 256) and clip.gt.point_map.shape == (2, 128, 256, 3)
    small = _clip(bench, size=(64, 64), frames=1)  # centre crop of the width, no scaling
    np.testing.assert_allclose(small.batch["K"][0, 0].numpy(), stored_K(0) - [0, 0, 32, 0], rtol=1e-4, atol=0.01)


def test_size_must_fit_the_models():
    with pytest.raises(BenchmarkConfigError, match=r"callbacks\.benchmark_val\.size=null.*436x872"):
        output_crop(436, 872, None, "sintel/alley_1/00000_00050_rgb.mp4")
    with pytest.raises(BenchmarkConfigError, match=r"callbacks\.benchmark_val\.size"):
        BenchmarkValidation(root=".", size=[60, 128], enabled=True)
    with pytest.raises(BenchmarkConfigError, match=r"callbacks\.benchmark_val\.names.*'nope'"):
        BenchmarkValidation(root=".", names=["nope"], enabled=True)


# -- the switch, errors, broken clips -----------------------------------------------------------------


class _FakeTrainer:
    is_global_zero, sanity_checking, global_step, loggers = True, False, 5, []


def test_disabled_reads_nothing_and_does_nothing(tmp_path):
    cb = BenchmarkValidation(root=tmp_path / "missing", names=["bogus"], size=[1, 2], enabled=False)
    cb.setup(_FakeTrainer(), object(), "fit")  # an object without predict_points: never asked
    cb.on_validation_epoch_end(_FakeTrainer(), object())
    assert cb.clips == [] and not cb._loaded and cb.last_results == {}


def test_missing_root_or_benchmark_names_the_key(tmp_path, bench):
    class Task(L.LightningModule):
        def predict_points(self, batch):
            raise AssertionError("not reached")

    missing = BenchmarkValidation(root=tmp_path / "missing", enabled=True)
    with pytest.raises(FileNotFoundError, match=r"callbacks\.benchmark_val\.root=.*missing"):
        missing.setup(_FakeTrainer(), Task(), "fit")
    no_name = BenchmarkValidation(root=bench, names=["kitti"], enabled=True)
    with pytest.raises(FileNotFoundError, match=r"callbacks\.benchmark_val\.names.*kitti/filename_list\.txt"):
        no_name.setup(_FakeTrainer(), Task(), "fit")
    with pytest.raises(TypeError, match="predict_points"):
        BenchmarkValidation(root=bench, enabled=True).setup(_FakeTrainer(), L.LightningModule(), "fit")


def test_a_broken_clip_is_skipped_and_counted(tmp_path):
    bench = make_bench(tmp_path, {"a": 2, "b": 2, "c": 2})
    (bench / "sintel" / "b/00000_00002_data.hdf5").write_bytes(b"not an hdf5 file")
    (bench / "sintel" / "c/00000_00002_rgb.mp4").write_bytes(b"not a video")
    cb = BenchmarkValidation(root=bench, clips=3, frames=2, enabled=True)
    cb.load()
    assert [c.key for c in cb.clips] == ["sintel/a/00000_00002"]
    assert sorted(cb.skipped) == ["sintel/b/00000_00002_rgb.mp4", "sintel/c/00000_00002_rgb.mp4"]
    assert "b/00000_00002_data.hdf5" in cb.skipped["sintel/b/00000_00002_rgb.mp4"]
    assert "c/00000_00002_rgb.mp4" in cb.skipped["sintel/c/00000_00002_rgb.mp4"]


def test_config_switch_composes_checks_and_instantiates(tmp_path, bench):
    base = ["+experiment=vae_stage1", "preset=quickstart", f"paths.root_dir={tmp_path}"]
    cb = instantiate(compose_vae(base, hydra_node=False).callbacks.benchmark_val)
    assert isinstance(cb, BenchmarkValidation) and not cb.enabled
    on = [*base, "callbacks.benchmark_val.enabled=true"]
    with pytest.raises(ConfigError, match=r"callbacks\.benchmark_val\.root=.*data/benchmarks"):
        validate_config(compose_vae(on, hydra_node=False))
    with pytest.raises(ConfigError, match=r"callbacks\.benchmark_val\.names.*'kitti'"):
        validate_config(compose_vae([*on, f"paths.bench_dir={bench}", "callbacks.benchmark_val.names=[kitti]"],
                                    hydra_node=False))
    cfg = compose_vae([*on, f"paths.bench_dir={bench}", "callbacks.benchmark_val.size=[64,128]"], hydra_node=False)
    validate_config(cfg)
    cb = instantiate(cfg.callbacks.benchmark_val)
    assert cb.enabled and cb.root == bench and cb.names == ["sintel"] and cb.size == (64, 128)
    assert cb.every_n_steps == cfg.stage.quickstart.val_every


# -- scoring and logging under Trainer.fit ------------------------------------------------------------


def _trainer(tmp_path, cb, **kw) -> L.Trainer:
    logger = TensorBoardLogger(tmp_path, name="tb", version="")
    return L.Trainer(accelerator="cpu", devices=1, logger=logger, callbacks=[cb], val_check_interval=1,
                     limit_val_batches=1, enable_checkpointing=False, enable_progress_bar=False,
                     enable_model_summary=False, default_root_dir=tmp_path, **kw)


class GTStub(L.LightningModule):
    """predict_points returns the benchmark GT times 3: a perfect prediction up to the protocol's scale."""

    def __init__(self, cb: BenchmarkValidation):
        super().__init__()
        self.layer = torch.nn.Linear(1, 1)
        self.cb = cb

    def training_step(self, batch, batch_idx):
        return self.layer(batch).square().mean()

    def validation_step(self, batch, batch_idx):
        return None

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def predict_points(self, batch):
        gt = {c.key: c.gt for c in self.cb.clips}[batch["key"][0]]
        assert batch["depth"].device == self.device and not self.training
        return gt.point_map[None].to(self.device) * 3, gt.valid_mask[None].to(self.device)


def test_stub_prediction_scores_perfectly_and_is_logged(tmp_path, bench):
    cb = BenchmarkValidation(root=bench, clips=2, frames=4, enabled=True)
    runs = []
    run = cb.run
    cb.run = lambda *a: runs.append(a[-1]) or run(*a)
    data = DataLoader(torch.ones(4, 1), batch_size=1)
    trainer = _trainer(tmp_path, cb, max_steps=2, num_sanity_val_steps=1)
    trainer.fit(GTStub(cb), data, data)
    assert runs == [1, 2]  # after each validation, never during the sanity pass
    metrics = trainer.callback_metrics
    for prefix in ("val_bench/sintel", "val_bench"):
        assert float(metrics[f"{prefix}/rel_p"]) < 1e-4 and float(metrics[f"{prefix}/delta_p"]) == 1.0
        assert float(metrics[f"{prefix}/rel_d"]) < 1e-4 and float(metrics[f"{prefix}/delta_d"]) == 1.0
    assert float(metrics["val_bench/skipped_clips"]) == 0
    acc = EventAccumulator(str(tmp_path / "tb")).Reload()
    assert {"val_bench/rel_p", "val_bench/sintel/delta_p"} <= set(acc.Tags()["scalars"])
    assert "val_bench/sintel/grid" in acc.Tags()["images"]


def test_every_n_steps_spaces_the_runs(tmp_path, bench):
    cb = BenchmarkValidation(root=bench, clips=1, frames=1, every_n_steps=2, enabled=True)
    runs = []
    run = cb.run
    cb.run = lambda *a: runs.append(a[-1]) or run(*a)
    data = DataLoader(torch.ones(4, 1), batch_size=1)
    _trainer(tmp_path, cb, max_steps=4, num_sanity_val_steps=0).fit(GTStub(cb), data, data)
    assert runs == [1, 3]


def test_tiny_vae_fit_logs_benchmark_metrics(tmp_path, bench):
    from gcrafter.tasks.vae import VAEStage1Task

    torch.manual_seed(0)
    task = VAEStage1Task(svd=TINY_SVD, pmap_vae=TINY_PMAP_VAE, optimizer=functools.partial(torch.optim.AdamW, lr=1e-4))
    cb = BenchmarkValidation(root=bench, clips=1, frames=2, size=[64, 64], enabled=True)
    data = DataLoader([train_batch(B=1, T=1, H=32, W=64)], batch_size=None)
    trainer = _trainer(tmp_path, cb, max_steps=1, num_sanity_val_steps=0)
    trainer.fit(task, data, data)
    assert "val/rel_p" in trainer.callback_metrics
    for key in ("val_bench/rel_p", "val_bench/sintel/rel_p", "val_bench/delta_d"):
        assert torch.isfinite(trainer.callback_metrics[key]), key
    acc = EventAccumulator(str(tmp_path / "tb")).Reload()
    assert "val_bench/rel_p" in acc.Tags()["scalars"] and "val_bench/sintel/grid" in acc.Tags()["images"]
    points, mask = task.predict_points(cb.clips[0].batch)
    assert points.shape == (1, 2, 64, 64, 3) and mask.shape == (1, 2, 64, 64) and mask.dtype == torch.bool


def test_unet_predict_points_is_deterministic(tmp_path):
    from gcrafter.models.priors import get_prior
    from gcrafter.tasks.unet import UNetStage1Task
    from tests.unet_fixtures import TINY_SVD as UNET_SVD
    from tests.unet_fixtures import TINY_UNET, adamw, tiny_batch, write_vae_export

    torch.manual_seed(0)
    task = UNetStage1Task(svd=UNET_SVD, unet=TINY_UNET, prior=get_prior("flat"), optimizer=adamw(), variant="diff",
                          init_from=str(write_vae_export(tmp_path / "vae"))).eval()
    batch = tiny_batch(B=1, T=2)
    points, mask = task.predict_points(batch)
    assert points.shape == (1, 2, 16, 32, 3) and mask.shape == (1, 2, 16, 32) and mask.dtype == torch.bool
    again, _ = task.predict_points(batch)
    assert torch.equal(points, again)
