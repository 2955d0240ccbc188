"""The Table 4 sweep end to end through ``train.py -m`` (slow: real processes, ~40 s on 2 cores): stage 1 of two
rows, stage 2 of the row with temporal layers from that multirun dir, and the summary table over both."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcrafter.cli.sweep_summary import main as sweep_summary
from tests.vae_fixtures import build_tiny_shards

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _sweep(tmp_path: Path, shards: str, *args: str) -> None:
    cmd = [sys.executable, str(ROOT / "train.py"), "-m", *args, "preset=quickstart", f"paths.root_dir={tmp_path}",
           f"paths.data_dir={shards}", "data.resolution=null", "data.num_workers=0", "data.val_clips=1",
           "stage.quickstart.batch_size=1", "stage.quickstart.max_steps=2", "stage.quickstart.val_every=2",
           "trainer.limit_val_batches=1", "trainer.enable_model_summary=false", "callbacks.progress.refresh_rate=0"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=900, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_vae_ablation_sweep_layout_and_summary(tmp_path, capsys):
    shards = build_tiny_shards(tmp_path / "shards")
    s1, s2 = tmp_path / "s1", tmp_path / "s2"
    _sweep(tmp_path, shards, "+experiment=vae_stage1", "+sweep=vae_ablation", "+vae_ablation=r1_cuboid,r4_full",
           f"hydra.sweep.dir={s1}")
    assert sorted(p.name for p in s1.iterdir() if p.is_dir()) == ["r1_cuboid", "r4_full"]  # subdir: the row name
    for row in ("r1_cuboid", "r4_full"):
        run = s1 / row
        info = json.loads((run / "run.json").read_text())
        assert (info["stage"], info["preset"], info["status"], info["global_step"]) == (
            "vae_stage1", "quickstart", "finished", 2)
        assert {"val/rel_p", "val/rel_p_first"} <= set(info["metrics"])
        assert (run / "config.yaml").is_file() and (run / "export" / "point_map_vae" / "config.json").is_file()
        assert (run / "checkpoints" / "last.ckpt").is_file() and any((run / "tensorboard").glob("events.out.*"))
    in_channels = json.loads((s1 / "r1_cuboid" / "export" / "point_map_vae" / "config.json").read_text())["in_channels"]
    assert in_channels == 5  # the cuboid row's VAE
    _sweep(tmp_path, shards, "+experiment=vae_stage2", "+sweep=vae_ablation_stage2", f"sweep_from={s1}",
           "+vae_ablation=r4_full", "stage.quickstart.frames=[2,3]", f"hydra.sweep.dir={s2}")
    info = json.loads((s2 / "r4_full" / "run.json").read_text())
    assert info["status"] == "finished" and info["init_from"] == str(s1 / "r4_full" / "export")
    assert sweep_summary([str(s1), str(s2)]) == 0
    out = capsys.readouterr().out
    assert "| r1_cuboid | vae_stage1 | cuboid | yes | no | yes |" in out
    assert "| r4_full | vae_stage1 | decoupled | yes | yes | yes |" in out
    assert "| r4_full | vae_stage2 | decoupled | yes | yes | yes |" in out
    assert len((s1 / "summary.csv").read_text().splitlines()) == 4  # header + 3 runs
