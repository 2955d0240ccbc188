"""Decode the chosen frames of one shard sample into compact tensors (the per-clip part of the batch contract).

Only the frames of the chosen window are decoded (the sample's other members stay bytes). RGB JPEGs are
decoded with OpenCV, depth PNGs as uint16 codes; codes and masks are resampled by nearest neighbour (never
blending valid with invalid) and turned into depth through a per-clip lookup table; the clip is divided by
its shared scale (:func:`gcrafter.geometry.clip_scale`: mean valid z = 1). Priors, when present, are
decoded the same way and divided by the same factor.
"""

from __future__ import annotations

import numpy as np
import torch

from gcrafter.geometry import CoverCrop, clip_scale

from .codec import CorruptMember, decode_depth_png, decode_meta, decode_rgb_jpeg, depth_lut, member
from .resample import crop_intrinsics_np, is_identity, nearest_indices, resample_rgb, zoom_crop

__all__ = ["FLOAT16_MAX", "clip_start", "decode_window", "has_priors", "sample_meta"]

FLOAT16_MAX = 65000.0  # normalised depth is clamped below float16's largest finite value (65504)


def sample_meta(sample: dict) -> dict:
    """Parsed, validated ``meta.json`` of a raw sample (cached in the sample as ``_meta``)."""
    meta = sample.get("_meta")
    if meta is None:
        if "meta.json" not in sample:
            raise CorruptMember(f"{sample.get('__key__')}: no meta.json member")
        meta = decode_meta(sample["meta.json"], f"{sample.get('__url__', '?')}:{sample.get('__key__')}/meta.json")
        sample["_meta"] = meta
    return meta


def clip_start(sample: dict) -> int:
    """Position of the clip's first frame in its sequence, from ``__key__ = "<sequence>/<start:06d>"``."""
    key = sample.get("__key__", "")
    try:
        return int(key.rsplit("/", 1)[1])
    except (IndexError, ValueError) as exc:
        raise CorruptMember(f"__key__ {key!r} is not '<sequence>/<start:06d>'") from exc


def has_priors(sample: dict, positions: list[int]) -> bool:
    """True when ``meta.prior`` and every ``NNN.prior.png`` of ``positions`` are present."""
    return "prior" in sample_meta(sample) and all(member(p, "prior.png") in sample for p in positions)


def _member(sample: dict, name: str) -> bytes:
    try:
        return sample[name]
    except KeyError:
        raise CorruptMember(f"{sample.get('__key__')}: member {name!r} missing") from None


def _codes(sample: dict, name: str, height: int, width: int, idx) -> np.ndarray:
    codes = decode_depth_png(_member(sample, name))
    if codes.shape != (height, width):
        raise CorruptMember(f"{sample.get('__key__')}: {name} is {codes.shape}, meta says {(height, width)}")
    return codes if idx is None else codes[idx[0][:, None], idx[1][None, :]]


def _zoom_nf(nf: np.ndarray, crop: CoverCrop) -> np.ndarray:
    """Released ``(nfx, nfy)`` (``x/z = nfx * linspace(-1, 1, W)``) after a resize + crop; ``[T, 2]``."""
    sx = (crop.out_w - 1) / max(crop.in_w - 1, 1) / crop.scale_x
    sy = (crop.out_h - 1) / max(crop.in_h - 1, 1) / crop.scale_y
    return nf * np.array([sx, sy])


def decode_window(
    sample: dict,
    positions: list[int],
    out_size: tuple[int, int] | None = None,
    zoom: float = 1.0,
    priors: bool = False,
) -> dict:
    """Frames ``positions`` of a raw sample -> one clip of the batch contract (no batch dim).

    ``out_size = (h, w)`` cover-resizes the stored frames (``None`` keeps them); ``zoom >= 1`` magnifies before
    the centre crop (random-resize augmentation). Returns ``rgb`` uint8 ``[T, 3, h, w]``, ``depth`` float16
    ``[T, h, w]`` (mean valid z = 1), ``mask`` bool ``[T, h, w]``, ``K`` float32 ``[T, 4]``, ``key`` str, and
    with ``priors`` also ``prior_depth`` float16, ``prior_mask`` bool, ``prior_nf`` float32 ``[T, 2]``.
    Raises :class:`CorruptMember` (or another decode error) for a broken sample.
    """
    meta = sample_meta(sample)
    H, W = int(meta["height"]), int(meta["width"])
    oh, ow = out_size if out_size is not None else (H, W)
    crop = zoom_crop(H, W, oh, ow, zoom)
    idx = None if is_identity(crop) else nearest_indices(crop)
    n = len(meta["frame_ids"])
    if not positions or min(positions) < 0 or max(positions) >= n:
        raise ValueError(f"{sample.get('__key__')}: positions {positions} outside the clip's {n} frames")
    T = len(positions)
    rgb = np.empty((T, oh, ow, 3), np.uint8)
    codes = np.empty((T, oh, ow), np.uint16)
    for t, p in enumerate(positions):
        img = decode_rgb_jpeg(_member(sample, member(p, "rgb.jpg")))
        if img.shape[:2] != (H, W):
            raise CorruptMember(f"{sample.get('__key__')}: frame {p} RGB is {img.shape[:2]}, meta says {(H, W)}")
        rgb[t] = resample_rgb(img, crop)
        codes[t] = _codes(sample, member(p, "depth.png"), H, W, idx)
    mask = torch.from_numpy(codes > 0)  # [T, h, w]
    depth = torch.from_numpy(depth_lut(*meta["depth_range"])[codes])  # [T, h, w] float32
    scale = clip_scale(depth, mask)  # [] mean valid z of the clip
    K = crop_intrinsics_np(np.asarray([meta["K"][p] for p in positions], np.float64), crop)  # [T, 4]
    out = {
        "rgb": torch.from_numpy(rgb).permute(0, 3, 1, 2).contiguous(),  # [T, 3, h, w]
        "depth": (depth / scale).clamp_max(FLOAT16_MAX).to(torch.float16),  # [T, h, w]
        "mask": mask,
        "K": torch.from_numpy(K.astype(np.float32)),  # [T, 4]
        "key": f"{meta['dataset']}/{meta['sequence']}/{clip_start(sample) + positions[0]:06d}",
    }
    if priors:
        prior = meta["prior"]
        pcodes = np.stack([_codes(sample, member(p, "prior.png"), H, W, idx) for p in positions])  # [T, h, w]
        pdepth = torch.from_numpy(depth_lut(*prior["depth_range"])[pcodes])  # [T, h, w]
        out["prior_depth"] = (pdepth / scale).clamp_max(FLOAT16_MAX).to(torch.float16)
        out["prior_mask"] = torch.from_numpy(pcodes > 0)
        nf = _zoom_nf(np.asarray([prior["nf"][p] for p in positions], np.float64), crop)  # [T, 2]
        out["prior_nf"] = torch.from_numpy(nf.astype(np.float32))
    return out
