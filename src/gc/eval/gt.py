"""Benchmark ground truth in the released layout: ``filename_list.txt`` and the per-clip HDF5 files.

``<GT>/filename_list.txt`` has one ``"<seq>/<st>_<ed>_rgb.mp4 <seq>/<st>_<ed>_data.hdf5"`` line per clip;
each HDF5 holds ``point_map`` (float16 ``[T, H, W, 3]``), ``valid_mask`` (bool ``[T, H, W]``) and
``disparity`` (float16 ``[T, H, W]``). Written by ``python -m data_prep benchmark`` or the release's scripts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch

__all__ = ["ClipEntry", "GTClip", "GTError", "load_gt", "read_filename_list"]

LIST_NAME = "filename_list.txt"


class GTError(ValueError):
    """The ground truth is missing or malformed; the message names the file and what was expected."""


@dataclass(frozen=True)
class ClipEntry:
    """One line of ``filename_list.txt``: paths relative to the GT folder."""

    video: str
    data: str

    @property
    def prediction(self) -> str:
        """Relative path of the matching prediction (released ``run.py``: the video path with ``.npz``)."""
        return self.video[:-4] + ".npz" if self.video.endswith(".mp4") else self.video + ".npz"


@dataclass
class GTClip:
    """``point_map [T, H, W, 3]`` float32, ``valid_mask [T, H, W]`` bool, ``disparity [T, H, W]`` float32."""

    point_map: torch.Tensor
    valid_mask: torch.Tensor
    disparity: torch.Tensor | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.valid_mask.shape)

    @property
    def depth(self) -> torch.Tensor:
        return self.point_map[..., 2]


def read_filename_list(gt_dir: str | Path) -> list[ClipEntry]:
    """The clips of a benchmark folder, in file order."""
    path = Path(gt_dir) / LIST_NAME
    if not path.is_file():
        raise GTError(f"{path}: not found; --gt must be a benchmark folder BENCH/NAME holding {LIST_NAME}")
    entries = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 2:
            raise GTError(f"{path}:{n}: expected '<video>.mp4 <data>.hdf5', got {line!r}")
        entries.append(ClipEntry(parts[0], parts[1]))
    return entries


def load_gt(path: str | Path, frames: int | None = None) -> GTClip:
    """Read one clip's HDF5 (all frames, or the first ``frames``); :class:`GTError` naming the file and key when
    it is missing or inconsistent."""
    path = Path(path)
    if not path.is_file():
        raise GTError(f"{path}: ground-truth file not found")
    rows = slice(None) if frames is None else slice(0, int(frames))  # frames are chunked one by one: a cheap read
    try:
        with h5py.File(path, "r") as f:
            for key in ("point_map", "valid_mask"):
                if key not in f:
                    raise GTError(f"{path}: no dataset {key!r} (has {sorted(f.keys())})")
            pm = np.asarray(f["point_map"][rows], dtype=np.float32)
            vm = np.asarray(f["valid_mask"][rows]).astype(bool)
            disp = np.asarray(f["disparity"][rows], dtype=np.float32) if "disparity" in f else None
    except OSError as e:
        raise GTError(f"{path}: cannot read HDF5 ({e})") from e
    if pm.ndim != 4 or pm.shape[-1] != 3 or vm.shape != pm.shape[:-1]:
        raise GTError(f"{path}: point_map {pm.shape} and valid_mask {vm.shape}: expected [T, H, W, 3] and [T, H, W]")
    return GTClip(torch.from_numpy(pm), torch.from_numpy(vm), None if disp is None else torch.from_numpy(disp))
