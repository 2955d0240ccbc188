"""The quickstart chain learns: VAE stage 1, then UNet stage 1 in both variants from it (the quickstart preset's
learning rate for the tiny UNet), each ending with val/rel_p at least 20% below its validation before training.
Slow: three real train.py runs of the documented quickstart."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _train(tmp_path: Path, run_dir: Path, *overrides: str) -> dict:
    cmd = [sys.executable, str(ROOT / "train.py"), "preset=quickstart", f"paths.root_dir={tmp_path}",
           f"hydra.run.dir={run_dir}", "callbacks.progress.refresh_rate=0", "trainer.enable_model_summary=false",
           *overrides]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=3000, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    info = json.loads((run_dir / "run.json").read_text())
    assert info["status"] == "finished"
    return info["metrics"]


def test_unet_quickstart_learns_in_both_variants(tmp_path):
    vae = tmp_path / "outputs" / "vae_stage1" / "run"
    m = _train(tmp_path, vae, "+experiment=vae_stage1")
    assert m["val/rel_p"] < m["val/rel_p_first"], m
    for variant in ("diff", "determ"):
        m = _train(tmp_path, tmp_path / "outputs" / f"unet_{variant}", "+experiment=unet_stage1",
                   f"model.variant={variant}", f"init_from={vae}")
        assert m["val/rel_p"] <= 0.8 * m["val/rel_p_first"], (variant, m)
