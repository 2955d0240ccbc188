"""Run directories: layout, discovery of a predecessor stage, resume checkpoints. No Hydra here.

A run directory holds ``config.yaml`` (the resolved config), ``run.json`` (stage, preset, status),
``checkpoints/`` (``last.ckpt`` + top-k), ``tensorboard/`` and, once training ends, ``export/`` with the
trained networks in the released ``save_pretrained`` layout (``point_map_vae/``, ``unet_diff/`` ...).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

__all__ = [
    "EXPORT_DIR",
    "find_latest_run",
    "read_run_info",
    "resolve_init_from",
    "resume_checkpoint",
    "write_run_info",
]

EXPORT_DIR = "export"
RUN_INFO = "run.json"


def write_run_info(run_dir: Path, **info) -> None:
    """Merge ``info`` into ``run_dir/run.json`` (written atomically)."""
    run_dir = Path(run_dir)
    path = run_dir / RUN_INFO
    data = read_run_info(run_dir)
    data.update(info, updated=time.strftime("%Y-%m-%dT%H:%M:%S"))
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)


def read_run_info(run_dir: Path) -> dict:
    """``run.json`` of a run directory, or ``{}``."""
    path = Path(run_dir) / RUN_INFO
    return json.loads(path.read_text()) if path.is_file() else {}


def find_latest_run(output_root: Path, stage: str, preset: str | None = None) -> Path | None:
    """Newest finished run of ``stage`` under ``output_root/<stage>/`` (same ``preset`` if given), with an export."""
    stage_dir = Path(output_root) / stage
    if not stage_dir.is_dir():
        return None
    candidates = []
    for run in stage_dir.iterdir():
        info = read_run_info(run)
        if info.get("status") != "finished" or not (run / EXPORT_DIR).is_dir():
            continue
        if preset is not None and info.get("preset") != preset:
            continue
        candidates.append((info.get("finished_at", 0.0), run.name, run))
    return max(candidates)[2] if candidates else None


def resolve_init_from(init_from: str | None, output_root: Path, previous: str | None, preset: str | None) -> Path | None:
    """Turn ``init_from`` (a run dir, an export dir, ``auto`` or None) into an export directory or None.

    ``auto`` with no ``previous`` stage gives None; ``auto`` with one raises ``FileNotFoundError`` naming the
    command that makes the missing predecessor.
    """
    if init_from in (None, "", "none", "null"):
        return None
    if init_from == "auto":
        if previous is None:
            return None
        run = find_latest_run(output_root, previous, preset)
        if run is None:
            hint = f"python train.py +experiment={previous}" + (f" preset={preset}" if preset and preset != "full" else "")
            raise FileNotFoundError(
                f"init_from=auto: no finished '{previous}' run (preset {preset}) under {Path(output_root) / previous}; "
                f"run `{hint}` first or pass init_from=RUN_DIR|EXPORT_DIR"
            )
        return run / EXPORT_DIR
    path = Path(init_from)
    if (path / EXPORT_DIR).is_dir():
        return path / EXPORT_DIR
    if path.is_dir():
        return path
    raise FileNotFoundError(f"init_from={init_from}: not a run directory (with {EXPORT_DIR}/) or an export directory")


def resume_checkpoint(resume: str | None) -> Path | None:
    """``resume=RUN_DIR`` -> ``RUN_DIR/checkpoints/last.ckpt`` (a ``.ckpt`` path is taken as is)."""
    if resume in (None, "", "none", "null"):
        return None
    path = Path(resume)
    if path.suffix == ".ckpt":
        ckpt = path
    else:
        ckpt = path / "checkpoints" / "last.ckpt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"resume={resume}: expected a checkpoint at {ckpt}")
    return ckpt
