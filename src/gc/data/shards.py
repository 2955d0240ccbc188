"""Finding shard sets on disk (``<root>/<dataset>/<split>-%06d.tar`` + ``manifest.json``), and building the
procedural ``synthetic`` set on first use."""

from __future__ import annotations

import json
import logging
from pathlib import Path

__all__ = ["ShardsNotFound", "dataset_manifest", "ensure_synthetic_shards", "list_shards"]

log = logging.getLogger(__name__)


class ShardsNotFound(FileNotFoundError):
    """A dataset's shard folder is missing or holds no shard of the requested split."""


def _hint(root: Path, dataset: str) -> str:
    if dataset == "synthetic":
        return f"build them with `python -m data_prep synthetic --out {root}`"
    return (f"build them with `python -m data_prep build {dataset} --root RAW --out {root}` "
            f"(or use the built-in data: `python -m data_prep synthetic --out {root}`)")


def list_shards(root: str | Path, dataset: str, split: str = "train") -> list[str]:
    """Sorted shard paths ``<root>/<dataset>/<split>-*.tar``; :class:`ShardsNotFound` naming the path otherwise."""
    root = Path(root)
    folder = root / dataset
    if not folder.is_dir():
        raise ShardsNotFound(f"shard directory {folder} does not exist; {_hint(root, dataset)}")
    urls = sorted(str(p) for p in folder.glob(f"{split}-*.tar"))
    if not urls:
        raise ShardsNotFound(f"shard directory {folder} holds no {split}-*.tar shards; {_hint(root, dataset)}")
    return urls


def dataset_manifest(root: str | Path, dataset: str) -> dict | None:
    """``<root>/<dataset>/manifest.json`` parsed, or ``None`` if absent or unreadable (logged)."""
    path = Path(root) / dataset / "manifest.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        log.warning("ignoring unreadable %s: %s", path, exc)
        return None


def ensure_synthetic_shards(root: str | Path, sequences: int = 8, frames: int = 24, val_sequences: int = 2,
                            seed: int = 0, height: int = 320, width: int = 640, workers: int = 1) -> Path:
    """Build ``<root>/synthetic`` (train and val splits) with ``data_prep``'s renderer unless it exists.

    Returns the dataset folder. This is what ``python -m data_prep synthetic --out ROOT`` does.
    """
    root = Path(root)
    folder = root / "synthetic"
    have_train = any(folder.glob("train-*.tar"))
    have_val = val_sequences <= 0 or any(folder.glob("val-*.tar"))
    if have_train and have_val:
        return folder
    from data_prep.build import BuildOptions, build  # lazy: data_prep is only needed to create shards
    from data_prep.synthetic import SyntheticReader

    log.info("building the synthetic shards under %s (first use)", folder)
    for split, n in (("train", sequences), ("val", val_sequences)):
        if n <= 0:
            continue
        reader = SyntheticReader(split=split, sequences=n, frames=frames, seed=seed, height=height, width=width)
        build(reader, root, BuildOptions(split=split, height=height, width=width, shard_frames=frames,
                                         workers=workers, progress=False))
    return folder
