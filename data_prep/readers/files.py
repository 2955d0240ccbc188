"""File reading shared by the readers: numbered-file listing, text/JSON/label-PNG loading that raises
:class:`CorruptFrame` naming the path, ray/disparity -> planar z through :mod:`gcrafter.geometry.points`,
and boolean options given as text."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import torch

from gcrafter.geometry.points import disparity_to_depth, ray_distance_to_depth

from .base import CorruptFrame
from .io import imread

__all__ = [
    "as_bool",
    "check_principal_point",
    "disparity_to_z",
    "numbered_files",
    "ray_to_z",
    "read_json",
    "read_label_png",
    "read_numbers",
    "subfolders",
]


def numbered_files(folder: Path, pattern: str) -> dict[int, str]:
    """``{number: file name}`` for files in ``folder`` whose whole name matches ``pattern`` (one ``(\\d+)``
    group), in increasing numeric order (never lexicographic); empty if ``folder`` does not exist."""
    rx = re.compile(pattern)
    if not folder.is_dir():
        return {}
    found = {}
    for p in folder.iterdir():
        m = rx.fullmatch(p.name)
        if m:
            found[int(m.group(1))] = p.name
    return dict(sorted(found.items()))


def subfolders(folder: Path, with_child: str | None = None) -> list[Path]:
    """Sorted sub-folders of ``folder`` (those holding a ``with_child`` folder, when given); empty if
    ``folder`` does not exist."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and (with_child is None or (p / with_child).is_dir()))


def read_json(path: Path) -> dict:
    """Parsed JSON; :class:`CorruptFrame` naming the path if missing or malformed."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise CorruptFrame(f"{path}: cannot read JSON ({e})") from e


def read_numbers(path: Path) -> list[list[float]]:
    """Whitespace-separated numbers, one list per non-empty line; :class:`CorruptFrame` if unreadable."""
    try:
        lines = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
        return [[float(x) for x in ln] for ln in lines]
    except (OSError, ValueError) as e:
        raise CorruptFrame(f"{path}: cannot read numbers ({e})") from e


def read_label_png(path: Path) -> np.ndarray:
    """An 8/16-bit label or mask PNG as stored (``[H, W]``, or ``[H, W, C]`` in cv2's B, G, R order)."""
    arr = imread(path, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise CorruptFrame(f"{path}: cannot decode PNG")
    return arr


def check_principal_point(K, shape, what: str, tol: float = 0.1) -> None:
    """:class:`CorruptFrame` when ``K``'s principal point, read from a file in pixels of the dataset's native
    resolution, lies more than ``tol`` of the image size from the centre of a frame of ``shape`` ``[H, W, ...]``:
    the frame has another resolution than the intrinsics (a resized or replaced file)."""
    h, w = shape[:2]
    cx, cy = float(K[2]), float(K[3])
    if abs(cx - w / 2) > tol * w or abs(cy - h / 2) > tol * h:
        raise CorruptFrame(f"{what}: principal point ({cx:g}, {cy:g}) does not fit a {w}x{h} frame (expected "
                           f"within {tol:.0%} of ({w / 2:g}, {h / 2:g})); the frame has another resolution")


def ray_to_z(distance: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Euclidean distance to the camera centre ``[H, W]`` -> planar z ``[H, W]`` float32 (same unit)."""
    d = torch.from_numpy(np.asarray(distance, dtype=np.float64))  # [H, W]
    z = ray_distance_to_depth(d, torch.as_tensor(np.asarray(K, dtype=np.float64)))  # [H, W]
    return z.numpy().astype(np.float32)


def disparity_to_z(disparity: np.ndarray, focal: float, baseline: float) -> np.ndarray:
    """Stereo disparity in pixels ``[H, W]`` -> z = focal * baseline / disparity ``[H, W]`` float32, 0 where
    the disparity is <= 0 or not finite."""
    d = torch.from_numpy(np.asarray(disparity, dtype=np.float64))  # [H, W]
    return disparity_to_depth(d, float(focal), float(baseline)).numpy().astype(np.float32)


def as_bool(value) -> bool:
    """A constructor option given as bool or as text (``"true"``/``"false"``/``"1"``/``"0"``)."""
    if isinstance(value, str):
        v = value.strip().lower()
        if v in ("1", "true", "yes", "on"):
            return True
        if v in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected a boolean option, got {value!r}")
    return bool(value)
