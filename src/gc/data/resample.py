"""Resize + crop of frames with exact intrinsics (numpy/OpenCV, used by the shard builder and the loader).

Geometry is a :class:`gcrafter.geometry.CoverCrop`: resize ``in_h x in_w`` to ``resized_h x resized_w``, then
crop ``[y0:y0+out_h, x0:x0+out_w]``. Output pixel centre ``j`` maps to input coordinate
``(j + x0 + 0.5) / scale_x - 0.5`` (OpenCV's pixel-centre convention), which is what
``CoverCrop.apply_to_intrinsics`` assumes. RGB is resampled with ``INTER_AREA`` when shrinking (resize,
then crop) and bilinearly otherwise, by one ``warpAffine`` that computes only the output pixels (the
random-resize zoom would otherwise resize up to 2.25x the output and then throw most of it away); depth
codes and masks take the nearest input pixel (two ``take``s, 6x faster than 2-D fancy indexing), so valid
and invalid values are never blended.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from gcrafter.geometry import CoverCrop, cover_crop_params

__all__ = [
    "crop_intrinsics_np",
    "crop_intrinsics_one",
    "is_identity",
    "nearest_indices",
    "resample_nearest",
    "resample_rgb",
    "take_nearest",
    "zoom_crop",
]


def is_identity(crop: CoverCrop) -> bool:
    """True when the crop leaves the image unchanged."""
    return (crop.in_h, crop.in_w) == (crop.resized_h, crop.resized_w) == (crop.out_h, crop.out_w)


@functools.lru_cache(maxsize=256)  # pure, and called for every decoded frame (its result is immutable)
def zoom_crop(in_h: int, in_w: int, out_h: int, out_w: int, zoom: float = 1.0) -> CoverCrop:
    """Cover-resize ``in`` to ``out`` (aspect kept, centre crop), magnified by ``zoom >= 1`` before the crop.

    ``zoom = 1`` is :func:`gcrafter.geometry.cover_crop_params`; ``zoom > 1`` is the paper's random-resize
    augmentation (resize up, then centre crop back to ``out``).
    """
    if zoom < 1.0:
        raise ValueError(f"zoom must be >= 1 (a smaller zoom would not cover the output), got {zoom}")
    base = cover_crop_params(in_h, in_w, out_h, out_w)
    if zoom == 1.0:
        return base
    rh = max(out_h, round(base.resized_h * zoom))
    rw = max(out_w, round(base.resized_w * zoom))
    return CoverCrop(in_h, in_w, rh, rw, (rh - out_h) // 2, (rw - out_w) // 2, out_h, out_w)


def nearest_indices(crop: CoverCrop) -> tuple[np.ndarray, np.ndarray]:
    """Input ``rows [out_h]`` and ``cols [out_w]`` nearest to each output pixel centre (exact integer maths)."""
    i = np.arange(crop.out_h, dtype=np.int64) + crop.y0
    j = np.arange(crop.out_w, dtype=np.int64) + crop.x0
    rows = ((2 * i + 1) * crop.in_h) // (2 * crop.resized_h)
    cols = ((2 * j + 1) * crop.in_w) // (2 * crop.resized_w)
    return np.clip(rows, 0, crop.in_h - 1), np.clip(cols, 0, crop.in_w - 1)


def resample_nearest(arr: np.ndarray, crop: CoverCrop) -> np.ndarray:
    """Nearest resampling of ``arr [H, W, ...]`` (depth, codes, masks) -> ``[out_h, out_w, ...]``."""
    if arr.shape[:2] != (crop.in_h, crop.in_w):
        raise ValueError(f"resample_nearest: array is {arr.shape[:2]}, crop expects {(crop.in_h, crop.in_w)}")
    if is_identity(crop):
        return arr
    return take_nearest(arr, nearest_indices(crop))


def take_nearest(arr: np.ndarray, idx: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``arr [H, W, ...]`` at ``idx = (rows [h], cols [w])`` (from :func:`nearest_indices`) -> ``[h, w, ...]``."""
    return arr.take(idx[0], axis=0).take(idx[1], axis=1)


def resample_rgb(rgb: np.ndarray, crop: CoverCrop) -> np.ndarray:
    """uint8 ``[H, W, 3]`` -> ``[out_h, out_w, 3]``: area filter when shrinking, bilinear otherwise."""
    if rgb.shape[:2] != (crop.in_h, crop.in_w):
        raise ValueError(f"resample_rgb: image is {rgb.shape[:2]}, crop expects {(crop.in_h, crop.in_w)}")
    if is_identity(crop):
        return rgb
    if (crop.resized_h, crop.resized_w) == (crop.in_h, crop.in_w):  # crop only
        return np.ascontiguousarray(rgb[crop.y0 : crop.y0 + crop.out_h, crop.x0 : crop.x0 + crop.out_w])
    if crop.resized_h < crop.in_h and crop.resized_w < crop.in_w:
        small = cv2.resize(rgb, (crop.resized_w, crop.resized_h), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(small[crop.y0 : crop.y0 + crop.out_h, crop.x0 : crop.x0 + crop.out_w])
    # output pixel centre j samples input (j + x0 + 0.5) / scale_x - 0.5: the resize-then-crop mapping
    sx, sy = crop.scale_x, crop.scale_y
    inverse = np.array([[1.0 / sx, 0.0, (crop.x0 + 0.5) / sx - 0.5], [0.0, 1.0 / sy, (crop.y0 + 0.5) / sy - 0.5]])
    return cv2.warpAffine(rgb, inverse, (crop.out_w, crop.out_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)  # [out_h, out_w, 3]


def crop_intrinsics_np(K: np.ndarray, crop: CoverCrop) -> np.ndarray:
    """``K [..., 4]`` of the input -> ``K`` of the output (float64).

    The numpy form of ``CoverCrop.apply_to_intrinsics`` (``resize_intrinsics`` then ``crop_intrinsics``),
    without the per-call cost of small torch ops: ``f' = f * s``, ``c' = (c + 0.5) * s - 0.5 - offset``.
    """
    K = np.asarray(K, dtype=np.float64)
    sx, sy = crop.scale_x, crop.scale_y
    scale = np.array([sx, sy, sx, sy])
    shift = np.array([0.0, 0.0, 0.5 * sx - 0.5 - crop.x0, 0.5 * sy - 0.5 - crop.y0])
    return K * scale + shift


def crop_intrinsics_one(K, crop: CoverCrop) -> tuple[float, float, float, float]:
    """One ``(fx, fy, cx, cy)`` through :func:`crop_intrinsics_np`'s formula, in Python floats (same float64
    arithmetic, no array round trip)."""
    fx, fy, cx, cy = (float(v) for v in K)
    sx, sy = crop.scale_x, crop.scale_y
    return fx * sx, fy * sy, cx * sx + (0.5 * sx - 0.5 - crop.x0), cy * sy + (0.5 * sy - 0.5 - crop.y0)
