"""Every shipped trainer config, on the CPU, runs two steps of the VAE and UNet quickstarts through train.py
(slow: real processes; DDP with 2 gloo processes). FSDP needs GPUs in Lightning: on the CPU it stops at start
with one line naming the strategy; ``ddp_multinode`` needs SLURM to launch its processes and is composed only
(``tests/test_train_config.py``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.unet_fixtures import write_vae_export
from tests.vae_fixtures import build_tiny_shards

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return build_tiny_shards(tmp_path_factory.mktemp("trainer_shards"))


def _train(tmp_path: Path, shards: str, experiment: str, trainer: str, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "train.py"), f"+experiment={experiment}", "preset=quickstart",
           f"trainer={trainer}", "trainer.accelerator=cpu", f"paths.root_dir={tmp_path}", f"paths.data_dir={shards}",
           "data.resolution=null", "data.num_workers=0", "data.val_clips=1", "stage.quickstart.batch_size=2",
           "stage.quickstart.max_steps=2", "stage.quickstart.val_every=2", "trainer.limit_val_batches=1",
           f"hydra.run.dir={tmp_path}/run", "trainer.enable_model_summary=false", "callbacks.progress.refresh_rate=0",
           *extra]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=1200, env=env)


STAGES = {"vae_stage1": [], "unet_stage1": ["stage.quickstart.frames=[1,2]"]}


@pytest.mark.parametrize("experiment", sorted(STAGES))
@pytest.mark.parametrize(("trainer", "devices"), [("default", 1), ("gpu", 1), ("quickstart", 1), ("ddp", 2)])
def test_trainer_runs_two_steps_on_the_cpu(shards, tmp_path, experiment, trainer, devices):
    extra = [*STAGES[experiment], f"trainer.devices={devices}"]
    if experiment.startswith("unet"):
        extra.append(f"init_from={write_vae_export(tmp_path / 'vae_export')}")
    proc = _train(tmp_path, shards, experiment, trainer, *extra)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["status"] == "finished" and info["global_step"] == 2 and info["precision"] == "32-true"
    assert info["batch"] == {"per_device": 2 // devices, "devices": devices, "accumulation": 1, "global": 2}
    out = proc.stdout + proc.stderr
    assert f"batch: {2 // devices} per device x {devices} devices x 1 accumulation = 2 global" in out


def test_fsdp_on_the_cpu_stops_in_one_line(shards, tmp_path):
    proc = _train(tmp_path, shards, "vae_stage1", "fsdp", "trainer.devices=2")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "fsdp" in proc.stderr.strip().splitlines()[-1] and not (tmp_path / "run").exists()
