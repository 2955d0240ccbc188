"""Resize + crop of frames with exact intrinsics (numpy/OpenCV, used by the shard builder and the loader).

Geometry is a :class:`gcrafter.geometry.CoverCrop`: resize ``in_h x in_w`` to ``resized_h x resized_w``, then
crop ``[y0:y0+out_h, x0:x0+out_w]``. Output pixel centre ``j`` maps to input coordinate
``(j + x0 + 0.5) / scale_x - 0.5`` (OpenCV's pixel-centre convention), which is what
``CoverCrop.apply_to_intrinsics`` assumes. RGB is resampled with ``INTER_AREA`` when shrinking (resize,
then crop) and bilinearly otherwise, by one ``warpAffine`` that computes only the output pixels (the
random-resize zoom would otherwise resize up to 2.25x the output and then throw most of it away); masks
take the nearest input pixel (two ``take``s, 6x faster than 2-D fancy indexing).

Depth (and stored priors) follow :func:`resample_depth`, the mask-aware rule: bilinear at the same
output-to-input mapping as the RGB warp where the 2x2 input samples that contribute are all valid and close
in depth (relative spread ``(max - min) / min <= max_rel_spread``, default :data:`MAX_REL_SPREAD`);
elsewhere (depth discontinuities, the edge of the valid region) only the contributing samples that are
valid and within ``max_rel_spread`` of the nearest sample keep their bilinear weights (renormalised), so
the result is the nearest sample's surface and never a blend across an edge or with an invalid pixel.
Validity is the nearest sample's (the mask is resampled by nearest).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from gcrafter.geometry import CoverCrop, cover_crop_params

MAX_REL_SPREAD = 0.05  # 2x2 depth samples within 5% of each other are one smooth surface (see resample_depth)
_QUAD = np.ones((2, 2), np.uint8)  # the 2x2 structuring element of a sample's quad (anchor at its top left)

__all__ = [
    "MAX_REL_SPREAD",
    "bilinear_taps",
    "crop_intrinsics_np",
    "crop_intrinsics_one",
    "is_identity",
    "nearest_indices",
    "resample_depth",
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


def _axis_taps(n_out: int, offset: int, n_in: int, resized: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear taps along one axis: ``(i0 [n_out], i1 [n_out], w1 [n_out])``, the input coordinate of output
    ``j`` being ``(j + offset + 0.5) * n_in / resized - 0.5`` (clamped to the image: replicated border).
    ``i1 = i0`` where ``w1 = 0``, so a sample with no weight is never one that must be valid."""
    x = (np.arange(n_out, dtype=np.float64) + offset + 0.5) * (n_in / resized) - 0.5
    x = np.clip(x, 0.0, n_in - 1)
    i0 = np.floor(x).astype(np.int64)
    w1 = x - i0
    i1 = np.where(w1 > 0, np.minimum(i0 + 1, n_in - 1), i0)
    return i0, i1, w1


@functools.lru_cache(maxsize=256)  # pure; the result's arrays are shared: read them, never modify them
def bilinear_taps(crop: CoverCrop) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """``((r0, r1, wy) [out_h], (c0, c1, wx) [out_w])``: the 2x2 input samples and weights of each output pixel
    (the RGB warp's pixel-centre mapping, also the one :func:`crop_intrinsics_np` assumes)."""
    return (_axis_taps(crop.out_h, crop.y0, crop.in_h, crop.resized_h),
            _axis_taps(crop.out_w, crop.x0, crop.in_w, crop.resized_w))


@functools.lru_cache(maxsize=256)  # pure; the result's arrays are shared: read them, never modify them
def _flat_taps(crop: CoverCrop) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat indices ``[out_h, out_w]`` of each output pixel's top-left tap into a ``[out_h, in_w]`` array
    (``c0``) and its top-right one (``c1``), and of its top-left sample into the ``[in_h, in_w]`` input."""
    (r0, _, _), (c0, c1, _) = bilinear_taps(crop)
    rows = np.arange(crop.out_h, dtype=np.intp)[:, None] * crop.in_w  # [h, 1]
    return rows + c0[None, :], rows + c1[None, :], r0[:, None].astype(np.intp) * crop.in_w + c0[None, :]


def resample_depth(depth: np.ndarray, crop: CoverCrop, max_rel_spread: float = MAX_REL_SPREAD,
                   mask: np.ndarray | None = None, clean: bool = False) -> np.ndarray:
    """Mask-aware resampling of depth ``[H, W]`` (0 = invalid) -> float32 ``[out_h, out_w]`` (0 = invalid).

    The rule (module docstring): where the samples of the 2x2 footprint are all valid and
    ``max / min - 1 <= max_rel_spread``, plain bilinear; otherwise the bilinear weights of the samples that
    are invalid or differ from the nearest sample by more than ``max_rel_spread`` (relative to it) are
    dropped and the rest renormalised; 0 where the nearest sample is invalid. So a smooth surface is
    interpolated, an edge stays a step (every output depth lies within ``max_rel_spread`` of its nearest
    input sample), and an invalid pixel never contributes. ``mask`` (bool ``[H, W]``) marks valid samples
    when given; otherwise valid means finite and > 0. ``clean``: ``depth`` is float32 and already finite and
    >= 0 (e.g. decoded through :func:`gcrafter.data.codec.depth_lut`), so it is used as it is.
    """
    if depth.shape != (crop.in_h, crop.in_w):
        raise ValueError(f"resample_depth: depth is {depth.shape}, crop expects {(crop.in_h, crop.in_w)}")
    if clean and mask is None and depth.dtype == np.float32:
        z = depth  # [H, W], 0 = invalid
    else:
        valid = depth > 0  # NaN compares False
        if mask is not None:
            valid &= mask.astype(bool, copy=False)
        valid &= depth < np.inf
        z = np.where(valid, depth, np.float32(0.0)).astype(np.float32, copy=False)  # [H, W], 0 = invalid
    if is_identity(crop):
        return z
    # min / max of each sample's 2x2 quad (samples i..i+1, j..j+1; the last row / column repeated)
    lo = cv2.erode(z, _QUAD, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)  # [H, W]
    hi = cv2.dilate(z, _QUAD, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)  # [H, W]
    hi -= lo  # the quad's spread
    lo *= np.float32(max_rel_spread)
    rough = (hi > lo) | ((lo == 0) & (hi > 0))  # [H, W]: a quad with an edge, or valid next to invalid
    (r0, r1, wy), (c0, c1, wx) = bilinear_taps(crop)
    tap0, tap1, quad = _flat_taps(crop)
    top = z.take(r0, axis=0)  # [h, W]
    rows = top + wy.astype(np.float32)[:, None] * (z.take(r1, axis=0) - top)  # [h, W] bilinear along y
    flat = rows.reshape(-1)
    out = flat.take(tap0)  # [h, w]
    out += wx.astype(np.float32) * (flat.take(tap1) - out)  # [h, w] plain bilinear (0 inside invalid areas)
    flat_edge = np.flatnonzero(rough.reshape(-1).take(quad))  # [n] (flat: 10x faster than a 2-D nonzero)
    if flat_edge.size:
        edge = np.divmod(flat_edge, crop.out_w)  # (rows [n], cols [n])
        out[edge] = _edge_values(z, edge, (r0, r1, wy), (c0, c1, wx), crop, max_rel_spread)
    return out


def _edge_values(z: np.ndarray, edge: tuple[np.ndarray, ...], ytaps, xtaps, crop: CoverCrop,
                 max_rel_spread: float) -> np.ndarray:
    """Depth at the output pixels ``edge`` (an ``np.nonzero`` tuple) from the samples of the nearest sample's
    surface: valid and within ``max_rel_spread`` of it, bilinear weights renormalised; 0 where it is invalid."""
    i, j = edge
    nr, nc = nearest_indices(crop)
    zn = z[nr[i], nc[j]]  # [n] nearest sample
    tol = np.float32(max_rel_spread) * zn
    acc = np.zeros(i.shape, np.float64)
    wsum = np.zeros(i.shape, np.float64)
    for rows, w_row in ((ytaps[0], 1.0 - ytaps[2]), (ytaps[1], ytaps[2])):
        for cols, w_col in ((xtaps[0], 1.0 - xtaps[2]), (xtaps[1], xtaps[2])):
            zk = z[rows[i], cols[j]]  # [n]
            w = w_row[i] * w_col[j] * ((zk > 0) & (np.abs(zk - zn) <= tol))
            acc += w * zk
            wsum += w
    # the nearest sample has weight >= 1/4 and passes its own test whenever it is valid
    return np.where(zn > 0, acc / np.maximum(wsum, 1e-12), 0.0).astype(np.float32)
