"""Per-rank step noise: ranks differ, runs repeat, a resumed run draws what the uninterrupted run drew."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import pytest
import torch

from gcrafter.tasks.step_rng import seed_for, step_generator
from tests.run_fixtures import NoiseProbe


def _records(out_dir: Path, rank: int = 0) -> dict[tuple[int, int], dict]:
    lines = (out_dir / f"rank{rank}.jsonl").read_text().splitlines()
    return {(r["step"], r["batch_idx"]): r for r in map(json.loads, lines)}


def _fit(root: Path, out_dir: Path, max_steps: int, ckpt: str | None = None, **kwargs) -> L.Trainer:
    out_dir.mkdir(parents=True, exist_ok=True)
    L.seed_everything(7)
    trainer = L.Trainer(default_root_dir=root, max_steps=max_steps, accelerator="cpu", logger=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0, **kwargs)
    trainer.fit(NoiseProbe(str(out_dir)), ckpt_path=ckpt)
    return trainer


def test_seed_mixes_every_coordinate():
    base = seed_for(7, 0, 3, 0)
    assert base == seed_for(7, 0, 3, 0)
    assert len({base, seed_for(8, 0, 3, 0), seed_for(7, 1, 3, 0), seed_for(7, 0, 4, 0), seed_for(7, 0, 3, 1)}) == 5
    a = torch.randn(8, generator=step_generator(7, 0, 3))
    torch.testing.assert_close(a, torch.randn(8, generator=step_generator(7, 0, 3)))
    assert not torch.equal(a, torch.randn(8, generator=step_generator(7, 1, 3)))


@pytest.mark.parametrize("accumulate", [1, 2])
def test_resume_draws_what_the_uninterrupted_run_drew(tmp_path, accumulate):
    full = _fit(tmp_path / "a", tmp_path / "full", 6, accumulate_grad_batches=accumulate)
    assert full.global_step == 6
    first = _fit(tmp_path / "b", tmp_path / "resumed", 3, accumulate_grad_batches=accumulate)
    ckpt = tmp_path / "half.ckpt"
    first.save_checkpoint(ckpt)
    torch.manual_seed(12345)  # the global RNG plays no part
    _fit(tmp_path / "b", tmp_path / "resumed", 6, ckpt=str(ckpt), accumulate_grad_batches=accumulate)
    uninterrupted, resumed = _records(tmp_path / "full"), _records(tmp_path / "resumed")
    assert len(uninterrupted) == 6 * accumulate and resumed.keys() == uninterrupted.keys()
    for key, rec in uninterrupted.items():
        assert resumed[key]["sigma"] == rec["sigma"] and resumed[key]["noise"] == rec["noise"], key
    sigmas = [tuple(r["sigma"]) for r in uninterrupted.values()]
    assert len(set(sigmas)) == len(sigmas)  # every micro-batch of every step draws anew


@pytest.mark.slow
def test_two_gloo_ranks_draw_different_noise(tmp_path):
    """Two real DDP processes (gloo, spawned): the same step draws different sigma and noise on each rank."""
    out = tmp_path / "noise"
    out.mkdir()
    trainer = L.Trainer(default_root_dir=tmp_path, max_steps=3, accelerator="cpu", devices=2, strategy="ddp_spawn",
                        logger=False, enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                        enable_checkpointing=False)
    L.seed_everything(7)
    trainer.fit(NoiseProbe(str(out)))
    r0, r1 = _records(out, 0), _records(out, 1)
    assert r0.keys() == r1.keys() and len(r0) == 3
    for key in r0:
        assert r0[key]["world_size"] == 2
        assert r0[key]["sigma"] != r1[key]["sigma"] and r0[key]["noise"] != r1[key]["noise"], key
