"""Predictions in the released layout: ``<PRED>/<seq>/<st>_<ed>_rgb.npz`` next to each GT clip.

Accepted contents (the released ``eval.py`` / ``eval_depth.py`` conventions):

- ``point_map`` (``[T, H, W, 3]``, any float dtype) with optional ``mask`` (bool ``[T, H, W]``; the
  protocol ignores it, as released): both protocols.
- ``disparity`` (``[T, H, W]``, affine-invariant disparity): the affine depth protocol only.
- ``depth`` (``[T, H, W]``): the affine depth protocol only.

A prediction at another resolution than the GT is resized to it: values bilinearly
(``align_corners=False``, no antialiasing, per frame and channel), the mask bilinearly then ``> 0.5``
(as the inference pipeline resizes its own outputs). A different frame count is an error.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["KINDS", "Prediction", "PredictionError", "load_prediction", "resize_values"]

KINDS = ("point_map", "disparity", "depth")  # looked up in this order


class PredictionError(ValueError):
    """A prediction file is missing or malformed; the message names the file and what was expected."""


@dataclass
class Prediction:
    """``kind`` in :data:`KINDS`; ``values`` float32 ``[T, H, W, 3]`` (point_map) or ``[T, H, W]``."""

    kind: str
    values: torch.Tensor
    mask: torch.Tensor | None = None
    resized_from: tuple[int, int] | None = None


def resize_values(values: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of ``[T, H, W]`` or ``[T, H, W, C]`` to ``size = (h, w)``."""
    channels_last = values.dim() == 4
    x = values.permute(0, 3, 1, 2) if channels_last else values[:, None]  # [T, C, H, W]
    x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    return x.permute(0, 2, 3, 1) if channels_last else x[:, 0]


def load_prediction(path: str | Path, gt_shape: tuple[int, int, int]) -> Prediction:
    """Read and check a prediction ``npz`` against the GT shape ``(T, H, W)``; resize when H, W differ."""
    path = Path(path)
    if not path.is_file():
        raise PredictionError(f"{path}: prediction not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            kind = next((k for k in KINDS if k in z.files), None)
            if kind is None:
                raise PredictionError(f"{path}: no key among {list(KINDS)} (has {z.files})")
            values = np.asarray(z[kind])
            mask = np.asarray(z["mask"]) if "mask" in z.files else None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        if isinstance(e, PredictionError):
            raise
        raise PredictionError(f"{path}: cannot read npz ({e})") from e
    want = 4 if kind == "point_map" else 3
    if values.ndim != want or (kind == "point_map" and values.shape[-1] != 3):
        layout = "[T, H, W, 3]" if kind == "point_map" else "[T, H, W]"
        raise PredictionError(f"{path}: {kind!r} has shape {values.shape}, expected {layout}")
    if not np.issubdtype(values.dtype, np.floating):
        raise PredictionError(f"{path}: {kind!r} has dtype {values.dtype}, expected a float array")
    T, H, W = gt_shape
    if values.shape[0] != T:
        raise PredictionError(f"{path}: {kind!r} has {values.shape[0]} frames, the ground truth has {T}")
    if mask is not None and mask.shape != values.shape[:3]:
        raise PredictionError(f"{path}: 'mask' {mask.shape} does not match {kind!r} {values.shape[:3]}")
    v = torch.from_numpy(values.astype(np.float32))
    m = None if mask is None else torch.from_numpy(mask.astype(bool))
    if not torch.isfinite(v).all():
        raise PredictionError(f"{path}: {kind!r} holds {int((~torch.isfinite(v)).sum())} non-finite values")
    resized = None
    if tuple(values.shape[1:3]) != (H, W):
        resized = tuple(values.shape[1:3])
        v = resize_values(v, (H, W))
        m = None if m is None else resize_values(m.float(), (H, W)) > 0.5
    return Prediction(kind, v, m, resized)
