"""``<root>/<dataset>/manifest.json``: schema version, dataset, build arguments, shards, totals, skipped frames.

Layout (top level covers every split built into the folder; ``splits`` holds each split's own view)::

    {"schema": 1, "dataset": "vkitti2", "video": true, "metric": true, "height": 320, "width": 640,
     "build": {...arguments of the latest build...},
     "shards": [{"name": "train-000000.tar", "split": "train", "samples": 7, "frames": 1000,
                 "bytes": 123, "sha256": "..."}, ...],
     "totals": {"shards": 3, "samples": 20, "frames": 2900, "bytes": 456},
     "skipped": {"total": 2, "reasons": {"CorruptFrame": 2}},
     "splits": {"train": {"build": {...}, "totals": {...}, "skipped": {...}, "skipped_examples": {...}}}}
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from .codec import SCHEMA_VERSION

__all__ = ["MANIFEST", "read_manifest", "record_mismatch", "sha256_file", "shard_record", "totals", "write_json_atomic",
           "write_manifest"]

MANIFEST = "manifest.json"


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def shard_record(path: str | Path, samples: int, frames: int) -> dict:
    """``{"name", "samples", "frames", "bytes", "sha256"}`` of a finished shard file."""
    path = Path(path)
    return {"name": path.name, "samples": int(samples), "frames": int(frames),
            "bytes": path.stat().st_size, "sha256": sha256_file(path)}


def record_mismatch(path: str | Path, record: dict, check_sha: bool = True) -> str | None:
    """Why the shard file ``path`` is not the one its manifest ``record`` describes (missing, another size, with
    ``check_sha`` another SHA-256; the path is not in the text), or None. A copy cut short at a sample boundary reads as a valid, shorter tar,
    so only the record tells."""
    path = Path(path)
    if not path.is_file():
        return f"listed in {MANIFEST} but missing"
    size = path.stat().st_size
    if "bytes" in record and size != record["bytes"]:
        return f"{size} bytes, its {MANIFEST} record {record['bytes']} (cut short or changed since it was built)"
    if check_sha and record.get("sha256") and sha256_file(path) != record["sha256"]:
        return f"its SHA-256 differs from its {MANIFEST} record (changed since it was built)"
    return None


def totals(shards: list[dict]) -> dict:
    """Sum of shards, samples, frames and bytes."""
    return {"shards": len(shards), "samples": sum(s["samples"] for s in shards),
            "frames": sum(s["frames"] for s in shards), "bytes": sum(s["bytes"] for s in shards)}


def write_json_atomic(path: str | Path, obj) -> None:
    """Write JSON to a temporary file and rename it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_manifest(dataset_dir: str | Path) -> dict | None:
    """The manifest of a dataset folder, or ``None`` if it has none."""
    path = Path(dataset_dir) / MANIFEST
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); remove it (a build rewrites it)") from exc


def write_manifest(
    dataset_dir: str | Path,
    *,
    dataset: str,
    split: str,
    build_args: dict,
    shards: list[dict],
    skipped: dict[str, int],
    skipped_examples: dict[str, list[str]] | None = None,
    skipped_inputs: list[dict] | None = None,
    video: bool,
    metric: bool,
    height: int,
    width: int,
    prior: dict | None = None,
) -> dict:
    """Write (merging other splits already in the folder) and return the manifest; ``prior`` is the section
    ``data_prep prior`` wrote, kept when no shard was rebuilt."""
    dataset_dir = Path(dataset_dir)
    old = read_manifest(dataset_dir) or {}
    splits = {k: v for k, v in old.get("splits", {}).items() if k != split}
    other_shards = [s for s in old.get("shards", []) if s.get("split") != split]
    mine = [{**s, "split": split} for s in shards]
    skipped = dict(sorted(skipped.items()))
    splits[split] = {
        "build": build_args,
        "totals": totals(mine),
        "skipped": {"total": sum(skipped.values()), "reasons": skipped},
        "skipped_examples": skipped_examples or {},
        "skipped_inputs": list(skipped_inputs or []),  # [{"input": path or scene, "reason": ...}] left out by the reader
    }
    all_shards = sorted(other_shards + mine, key=lambda s: s["name"])
    reasons: dict[str, int] = {}
    for sp in splits.values():
        for k, v in sp["skipped"]["reasons"].items():
            reasons[k] = reasons.get(k, 0) + v
    manifest = {
        "schema": SCHEMA_VERSION,
        "dataset": dataset,
        "video": bool(video),
        "metric": bool(metric),
        "height": int(height),
        "width": int(width),
        "build": build_args,
        "shards": all_shards,
        "totals": totals(all_shards),
        "skipped": {"total": sum(reasons.values()), "reasons": dict(sorted(reasons.items()))},
        "splits": dict(sorted(splits.items())),
    }
    if prior:
        manifest["prior"] = prior
    dataset_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(dataset_dir / MANIFEST, manifest)
    return manifest
