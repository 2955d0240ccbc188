"""Resize + crop of frames with exact intrinsics (numpy/OpenCV; depth in torch, on any device), used by the
shard builder and the loader.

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
import torch

from gcrafter.geometry import CoverCrop, cover_crop_params

MAX_REL_SPREAD = 0.05  # 2x2 depth samples within 5% of each other are one smooth surface (see resample_depth)

__all__ = [
    "MAX_REL_SPREAD",
    "bilinear_taps",
    "crop_intrinsics_np",
    "crop_intrinsics_one",
    "is_identity",
    "nearest_indices",
    "resample_depth",
    "resample_depth_frames",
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


@functools.lru_cache(maxsize=64)  # pure; the result's tensors are shared: read them, never modify them
def _device_taps(crop: CoverCrop, device: torch.device) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
    """:func:`bilinear_taps`, :func:`nearest_indices` and the second row / column of each top-left sample's
    2x2 quad (the border repeated) on ``device``: ``((r0, r1, wy, nr, r0 + 1), (c0, c1, wx, nc, c0 + 1))``."""
    sizes = (crop.in_h, crop.in_w)
    return tuple(tuple(torch.from_numpy(a).to(device) for a in (*taps, near, np.minimum(taps[0] + 1, n - 1)))
                 for taps, near, n in zip(bilinear_taps(crop), nearest_indices(crop), sizes))


def resample_depth(depth: np.ndarray, crop: CoverCrop, max_rel_spread: float = MAX_REL_SPREAD,
                   mask: np.ndarray | None = None) -> np.ndarray:
    """Mask-aware resampling of depth ``[H, W]`` (0 = invalid) -> float32 ``[out_h, out_w]`` (0 = invalid):
    :func:`resample_depth_frames` on the CPU. ``mask`` (bool ``[H, W]``) marks valid samples when given;
    otherwise valid means finite and > 0."""
    if depth.shape != (crop.in_h, crop.in_w):
        raise ValueError(f"resample_depth: depth is {depth.shape}, crop expects {(crop.in_h, crop.in_w)}")
    valid = (depth > 0) & (depth < np.inf)  # NaN compares False
    if mask is not None:
        valid &= mask.astype(bool, copy=False)
    z = np.where(valid, depth, np.float32(0.0)).astype(np.float32, copy=False)  # [H, W], 0 = invalid
    return resample_depth_frames(torch.from_numpy(z)[None], crop, max_rel_spread)[0].numpy()


def resample_depth_frames(z: torch.Tensor, crop: CoverCrop, max_rel_spread: float = MAX_REL_SPREAD) -> torch.Tensor:
    """The mask-aware rule (module docstring) on float32 depth ``z [N, H, W]`` (finite, >= 0, 0 = invalid; any
    device) -> ``[N, out_h, out_w]``. Where the 2x2 footprint is valid and ``max / min - 1 <= max_rel_spread``,
    plain bilinear; otherwise only the valid samples within ``max_rel_spread`` of the nearest sample keep their
    (renormalised) weights, so every output depth lies within ``max_rel_spread`` of its nearest input sample;
    0 where the nearest sample is invalid."""
    if is_identity(crop):
        return z
    (r0, r1, wy, nr, r0q), (c0, c1, wx, nc, c0q) = _device_taps(crop, z.device)
    top, bottom = z.index_select(1, r0), z.index_select(1, r0q)  # [N, h, W] each
    top, bottom = top.reshape(-1, crop.in_w), bottom.reshape(-1, crop.in_w)  # [N h, W]: 2-D column gathers
    q00, q01, q10, q11 = (x.index_select(1, c).view(-1, crop.out_h, crop.out_w)  # [N, h, w] each
                          for x, c in ((top, c0), (top, c0q), (bottom, c0), (bottom, c0q)))  # the 2x2 quad
    lo = torch.minimum(torch.minimum(q00, q01), torch.minimum(q10, q11))  # [N, h, w]
    spread = torch.maximum(torch.maximum(q00, q01), torch.maximum(q10, q11)) - lo
    lo *= max_rel_spread
    rough = (spread > lo) | ((lo == 0) & (spread > 0))  # [N, h, w]: a quad with an edge, or valid next to invalid
    # plain bilinear (0 inside invalid areas), along y then x; a tap with weight 0 may be the quad's second
    # row / column instead of the sample itself: it adds an exact 0
    fy, fx = wy.float()[:, None], wx.float()  # [h, 1], [w]
    left, right = q00 + fy * (q10 - q00), q01 + fy * (q11 - q01)  # [N, h, w]
    out = left + fx * (right - left)  # [N, h, w]
    n, i, j = rough.nonzero(as_tuple=True)  # [E] each: output pixels whose quad is rough
    if n.numel():
        zn = z[n, nr[i], nc[j]]  # [E] nearest sample
        tol = max_rel_spread * zn
        acc = torch.zeros(n.shape, dtype=torch.float64, device=z.device)
        wsum = torch.zeros_like(acc)
        for rr, w_row in ((r0, 1.0 - wy), (r1, wy)):
            for cc, w_col in ((c0, 1.0 - wx), (c1, wx)):
                zk = z[n, rr[i], cc[j]]  # [E]
                w = w_row[i] * w_col[j] * ((zk > 0) & ((zk - zn).abs() <= tol))  # [E] float64
                acc += w * zk
                wsum += w
        # the nearest sample has weight >= 1/4 and passes its own test whenever it is valid
        out[n, i, j] = torch.where(zn > 0, acc / wsum.clamp_min(1e-12), 0.0).float()
    return out
