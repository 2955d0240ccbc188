"""One clip's prediction (:class:`Prediction`) and its reader from a prediction ``.npz``.

The file is the released ``run.py`` output (``point_map`` float ``[T, H, W, 3]``, ``mask`` bool
``[T, H, W]``, as :class:`~gcrafter.export.npz.StreamingNpzWriter` writes it) or another method's result
for the evaluation (``disparity`` or ``depth`` ``[T, H, W]``). Optional intrinsics: ``intrinsics``/``K``
(``[4]``, ``[T, 4]``, ``[3, 3]`` or ``[T, 3, 3]``) or ``focal`` (``[T]`` or one value, centred principal
point). The evaluation (``gcrafter.eval.predictions``) and the pose tool (``gcrafter.poses.io``) check
what they each need on top.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "PREDICTION_KINDS",
    "Prediction",
    "PredictionError",
    "frame_selection",
    "frame_selection_text",
    "read_prediction",
]

PREDICTION_KINDS = ("point_map", "disparity", "depth")  # looked up in this order
_LAYOUT = {"point_map": "[T, H, W, 3]", "disparity": "[T, H, W]", "depth": "[T, H, W]"}


class PredictionError(ValueError):
    """A prediction file is missing or malformed; the message names the file and what was expected."""


@dataclass
class Prediction:
    """``kind`` in :data:`PREDICTION_KINDS`; ``values`` float32 ``[T, H, W, 3]`` (point_map) or ``[T, H, W]``.

    Arrays are numpy as read from a file (a model's output in memory may be torch tensors; the evaluation
    takes either). ``mask`` bool ``[T, H, W]`` or None; ``K [T, 4]`` (fx, fy, cx, cy, pixels) or None;
    ``path``: the file read; ``resized_from``: the file's ``(H, W)`` when the values were resized;
    ``depth_source``: what the affine depth protocol scores instead, when the file holds it too (released
    ``eval_depth.py`` takes ``disparity`` before ``point_map``).
    """

    kind: str
    values: Any
    mask: Any = None
    K: np.ndarray | None = None
    path: Path | None = None
    resized_from: tuple[int, int] | None = None
    depth_source: Prediction | None = None

    @property
    def point_map(self) -> Any:
        """``values`` of a point-map prediction ``[T, H, W, 3]``."""
        if self.kind != "point_map":
            raise PredictionError(f"{self.path}: holds {self.kind!r}, not a point map")
        return self.values


def frame_selection(path: str | Path) -> tuple[int, int]:
    """``(process_stride, process_length)``: which frames of its video a ``gcrafter-infer`` result holds (every
    ``process_stride``-th, the first ``process_length`` of those; -1: all), as stored in its npz; ``(1, -1)``
    for a file without them (the released ``run.py``'s own output, another method's result)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = ("process_stride", "process_length")
            if not all(k in z.files for k in keys):
                return 1, -1
            stride, length = (int(np.asarray(z[k]).reshape(())) for k in keys)
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise PredictionError(f"{path}: cannot read 'process_stride'/'process_length' ({e})") from e
    if stride < 1 or length == 0 or length < -1:
        raise PredictionError(f"{path}: 'process_stride' {stride} / 'process_length' {length}; expected a stride "
                              ">= 1 and a length > 0 or -1")
    return stride, length


def frame_selection_text(selection: tuple[int, int]) -> str:
    """``" (read with --process-stride S --process-length N)"`` for a :func:`frame_selection` other than every
    frame, ``""`` otherwise: for messages about a frame count."""
    if tuple(selection) == (1, -1):
        return ""
    return " (read with --process-stride {} --process-length {})".format(*selection)


def _intrinsics(z, key: str, T: int, H: int, W: int, path: Path) -> np.ndarray:
    """``K [T, 4]`` from an ``intrinsics``/``K`` key or a ``focal`` key of the open npz ``z``."""
    if key == "focal":
        f = np.asarray(z["focal"], np.float64).reshape(-1)
        if f.size not in (1, T):
            raise PredictionError(f"{path}: key 'focal' has {f.size} values; expected 1 or {T} (one per frame)")
        f = np.broadcast_to(f, (T,))
        return np.stack([f, f, np.full(T, (W - 1) / 2.0), np.full(T, (H - 1) / 2.0)], -1)
    a = np.asarray(z[key], np.float64)
    if a.shape in ((3, 3), (T, 3, 3)):
        a = np.stack([a[..., 0, 0], a[..., 1, 1], a[..., 0, 2], a[..., 1, 2]], -1)
    if a.shape == (4,):
        a = np.broadcast_to(a, (T, 4))
    if a.shape != (T, 4):
        raise PredictionError(f"{path}: key {key!r} has shape {a.shape}; expected [4], [{T}, 4], [3, 3] or [{T}, 3, 3]")
    return np.array(a)


def read_prediction(
    path: str | Path, kinds: tuple[str, ...] = PREDICTION_KINDS, single_frame: bool = False, intrinsics: bool = False
) -> Prediction:
    """Read the first of ``kinds`` found in the npz ``path`` (float32), its ``mask`` and, with ``intrinsics``, ``K``.

    ``single_frame`` also takes a point map ``[H, W, 3]`` (and mask ``[H, W]``) as one frame. Raises
    :class:`PredictionError` naming the file and key for a missing or unreadable file, a missing key, or
    a wrong shape or dtype.
    """
    path = Path(path)
    if not path.is_file():
        raise PredictionError(f"{path}: prediction not found")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise PredictionError(f"{path}: not a readable .npz file ({e})") from e
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise PredictionError(f"{path}: not a readable .npz file (a single array, expected an archive)")
    with z:
        kind = next((k for k in kinds if k in z.files), None)
        if kind is None:
            want = f"key {kinds[0]!r} (expected float {_LAYOUT[kinds[0]]})" if len(kinds) == 1 else f"key: one of {list(kinds)}"
            raise PredictionError(f"{path}: missing {want}; keys are {sorted(z.files)}")
        try:
            values = np.asarray(z[kind])
            mask = np.asarray(z["mask"]).astype(bool) if "mask" in z.files else None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            raise PredictionError(f"{path}: not a readable .npz file ({e})") from e
        if single_frame and kind == "point_map" and values.ndim == 3 and values.shape[-1] == 3:
            values = values[None]
            mask = mask[None] if mask is not None and mask.ndim == 2 else mask
        if values.ndim != (4 if kind == "point_map" else 3) or (kind == "point_map" and values.shape[-1] != 3):
            raise PredictionError(f"{path}: {kind!r} has shape {values.shape}; expected {_LAYOUT[kind]}")
        if not np.issubdtype(values.dtype, np.floating):
            raise PredictionError(f"{path}: {kind!r} has dtype {values.dtype}; expected a float array")
        T, H, W = values.shape[:3]
        if mask is not None and mask.shape != (T, H, W):
            raise PredictionError(f"{path}: 'mask' has shape {mask.shape}; expected [{T}, {H}, {W}] like {kind!r}")
        key = next((k for k in ("intrinsics", "K", "focal") if k in z.files), None) if intrinsics else None
        K = None if key is None else _intrinsics(z, key, T, H, W, path)
    return Prediction(kind, values.astype(np.float32), mask, K, path)
