"""End to end through train.py: UNet stage 1 then stage 2 (init_from=auto), quickstart preset, short runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid
from tests.unet_fixtures import write_vae_export

ROOT = Path(__file__).resolve().parents[1]


def _train(tmp_path: Path, *overrides: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "train.py"), "preset=quickstart", f"paths.root_dir={tmp_path}", *overrides]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, proc.stderr[-4000:]


@pytest.mark.slow
def test_unet_stages_through_train_py(tmp_path):
    vae = write_vae_export(tmp_path / "vae_export")
    short = ["stage.quickstart.max_steps=2", "stage.quickstart.val_every=2"]
    _train(tmp_path, "+experiment=unet_stage1", f"init_from={vae}", *short)
    _train(tmp_path, "+experiment=unet_stage2", *short)  # init_from=auto: the stage-1 run above
    runs = sorted((tmp_path / "outputs" / "unet_stage2").iterdir())
    info = json.loads((runs[-1] / "run.json").read_text())
    assert info["status"] == "finished" and "unet_stage1" in info["init_from"]
    export = runs[-1] / "export"
    assert (export / "point_map_vae" / "config.json").is_file() and (export / "svd" / "vae").is_dir()
    unet = UNetSpatioTemporalConditionModelVid2vid.from_pretrained(export / "unet_diff")
    assert unet.config.in_channels == 12
    for key in ("val/rel_p", "val/delta_p", "val/rel_d", "val/delta_d"):
        assert key in info["metrics"], key

    # the deterministic variant, both stages, from the command line (stage 2 again finds its stage 1)
    determ = ["model.variant=determ", *short]
    _train(tmp_path, "+experiment=unet_stage1", f"init_from={vae}", *determ)
    _train(tmp_path, "+experiment=unet_stage2", *determ)
    runs = sorted((tmp_path / "outputs" / "unet_stage2").iterdir())
    info = json.loads((runs[-1] / "run.json").read_text())
    assert info["status"] == "finished" and "unet_stage1" in info["init_from"]
    unet = UNetSpatioTemporalConditionModelVid2vid.from_pretrained(runs[-1] / "export" / "unet_determ")
    assert unet.config.in_channels == 8
    assert all(key in info["metrics"] for key in ("val/rel_p", "val/delta_p", "val/rel_d", "val/delta_d"))


@pytest.mark.slow
def test_table3_row_without_point_map_vae_trains_and_is_summarised(tmp_path, capsys):
    from gcrafter.cli.sweep_summary import main as sweep_summary

    _train(tmp_path, "+experiment=unet_stage1", "+unet_ablation=r4_no_pmap_vae", "init_from=null",
           "stage.quickstart.max_steps=2", "stage.quickstart.val_every=2")
    runs = sorted((tmp_path / "outputs" / "unet_stage1").iterdir())
    info = json.loads((runs[-1] / "run.json").read_text())
    assert info["status"] == "finished"
    assert "val/rel_d" in info["metrics"] and "val/delta_d" in info["metrics"]
    assert "val/rel_p" not in info["metrics"]
    export = runs[-1] / "export"
    assert (export / "unet_diff" / "config.json").is_file() and (export / "svd" / "vae" / "config.json").is_file()
    assert sweep_summary([str(runs[-1])]) == 0
    out = capsys.readouterr().out
    assert "| row | stage | variant | point-map VAE | Rel^d | δ^d | status |" in out
    assert "| r4_no_pmap_vae | unet_stage1 | diff | no |" in out
