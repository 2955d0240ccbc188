"""Training data: shard schema v1 codec, WebDataset streams, augmentation, the LightningDataModule.

``ShardDataModule`` and the stream classes are imported lazily (they pull in Lightning/webdataset), so
``import gcrafter.data.targets`` stays light.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "ShardDataModule": "datamodule",
    "TrainStream": "stream",
    "ValStream": "stream",
    "Source": "stream",
    "SKIPPED": "stream",
    "decode_window": "decode",
    "list_shards": "shards",
    "ShardsNotFound": "shards",
    "make_targets": "targets",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
