"""Clip -> WebDataset sample (schema v1), and an atomic, reproducible shard writer around ``wds.TarWriter``.

Each committed shard gets its member index beside it (``<shard>.index.json``, :mod:`gcrafter.data.tario`).
A sample holds ``meta.json`` and, per frame ``NNN`` from ``000``, ``NNN.rgb.jpg`` and ``NNN.depth.png``.
Values are pre-encoded ``bytes`` so that webdataset's own encoders (JPEG quality 100, 8-bit PNG) never run.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import webdataset as wds

from data_prep.readers.base import RawFrame
from gcrafter.data.tario import write_index

from .codec import (
    SCHEMA_VERSION,
    clip_key,
    depth_range,
    encode_depth,
    encode_depth_png,
    encode_meta,
    encode_rgb_jpeg,
    member,
)
from .manifest import shard_record

__all__ = ["AtomicShardWriter", "ClipRecord", "encode_clip", "json_frame_id"]

TAR_MTIME = 0  # fixed member mtime: identical inputs give byte-identical tars


def json_frame_id(frame_id) -> int | str:
    """A reader's frame id as a JSON value (ints stay ints, everything else becomes ``str``)."""
    if isinstance(frame_id, (bool, np.bool_)):
        return str(frame_id)
    if isinstance(frame_id, (int, np.integer)):
        return int(frame_id)
    return str(frame_id)


@dataclass
class ClipRecord:
    """Consecutive frames of one sequence, already at the stored resolution.

    ``start`` is the position of the first frame in the sequence's frame list (it names the key);
    ``extra_meta`` adds keys to ``meta.json`` (e.g. ``poses`` for the synthetic source).
    """

    dataset: str
    sequence: str
    start: int
    frame_ids: list
    frames: list[RawFrame]
    metric: bool
    video: bool
    extra_meta: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        return clip_key(self.sequence, self.start)


def encode_clip(clip: ClipRecord) -> dict:
    """A clip -> a sample dict ``{"__key__", "meta.json", "NNN.rgb.jpg", "NNN.depth.png", ...}`` of bytes.

    The depth codec range is the clip's valid range over all its frames.
    """
    if not clip.frames or len(clip.frames) != len(clip.frame_ids):
        raise ValueError(f"clip {clip.key}: {len(clip.frames)} frames for {len(clip.frame_ids)} frame ids")
    h, w = clip.frames[0].depth.shape
    for f in clip.frames:
        if f.depth.shape != (h, w):
            raise ValueError(f"clip {clip.key}: frame {f.frame_id} is {f.depth.shape}, expected {(h, w)}")
    depth = np.stack([f.depth for f in clip.frames])  # [T, H, W]
    mask = np.stack([f.mask for f in clip.frames])  # [T, H, W]
    dmin, dmax = depth_range(depth, mask)
    meta = {
        "schema": SCHEMA_VERSION,
        "dataset": clip.dataset,
        "sequence": clip.sequence,
        "frame_ids": [json_frame_id(i) for i in clip.frame_ids],
        "height": int(h),
        "width": int(w),
        "K": [[float(v) for v in np.asarray(f.K, dtype=np.float64).reshape(4)] for f in clip.frames],
        "metric": bool(clip.metric),
        "depth_range": [dmin, dmax],
        "video": bool(clip.video),
    }
    for k, v in clip.extra_meta.items():
        if k in meta:
            raise ValueError(f"clip {clip.key}: extra meta key {k!r} would overwrite a schema key")
        meta[k] = v
    sample = {"__key__": clip.key, "meta.json": encode_meta(meta)}
    for i, f in enumerate(clip.frames):
        sample[member(i, "rgb.jpg")] = encode_rgb_jpeg(f.rgb)
        sample[member(i, "depth.png")] = encode_depth_png(encode_depth(f.depth, f.mask, dmin, dmax))
    return sample


class AtomicShardWriter:
    """Write one shard under a temporary name and rename it into place only when complete (its member
    index is written just before).

    Use as a context manager: a clean exit commits (rename), an exception removes the temporary file.
    Members carry a fixed mtime, so identical samples give byte-identical tars.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.tmp, "wb")
        self._tar = wds.TarWriter(self._file, mtime=TAR_MTIME, format="PAX_FORMAT")
        self.samples = 0
        self.frames = 0
        self.record: dict | None = None

    def write(self, sample: dict, frames: int) -> None:
        """Append one encoded sample holding ``frames`` frames."""
        self._tar.write(sample)
        self.samples += 1
        self.frames += frames

    def commit(self) -> dict:
        """Close, fsync and rename into place; returns the shard record (name, samples, frames, bytes, sha256)."""
        self._tar.close()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        write_index(self.tmp, self.path)
        os.replace(self.tmp, self.path)
        self.record = shard_record(self.path, self.samples, self.frames)
        return self.record

    def abort(self) -> None:
        """Drop the partial shard."""
        try:
            self._tar.close()
        except Exception:  # the partial file is discarded anyway
            pass
        self._file.close()
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> AtomicShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
