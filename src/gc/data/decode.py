"""Decode the chosen frames of shard samples straight into batch tensors (the batch contract).

Only the frames of the chosen window are decoded (a sample's other members stay bytes). RGB JPEGs are
decoded with OpenCV, depth PNGs as uint16 codes turned into float32 depth through the clip's lookup table,
then resampled by the mask-aware rule of :func:`gcrafter.data.resample.resample_depth` (bilinear on a smooth
surface, never blending across a depth edge or with an invalid pixel; the mask is the nearest sample's);
each clip is divided by its shared scale, the mean valid z over its frames (the rule of
:func:`gcrafter.geometry.clip_scale`), and stays float32, so the 16-bit codec is the only loss of precision.
Priors, when present, are decoded the same way and divided by the same factor.

Batch tensors are allocated once per batch and filled clip by clip: no per-clip stacking copies.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from gcrafter.geometry import CoverCrop

from .codec import CorruptMember, decode_depth_png, decode_meta, decode_rgb_jpeg, depth_lut, member
from .resample import (
    crop_intrinsics_np,
    crop_intrinsics_one,
    is_identity,
    resample_depth,
    resample_rgb,
    zoom_crop,
)
from .tario import known_complete, member_bytes

__all__ = ["BatchBuffer", "clip_start", "decode_into", "decode_window", "has_priors", "sample_meta"]

MIN_SCALE = 1e-3  # clip_scale's lower clamp


@functools.lru_cache(maxsize=1024)
def _shared_meta(data: bytes) -> dict:
    """``meta.json`` bytes -> parsed, validated meta, memoised: a resampled shard's clips are seen many times."""
    return decode_meta(data)


def sample_meta(sample: dict) -> dict:
    """Parsed, validated ``meta.json`` of a raw sample (cached in the sample as ``_meta``). Shared between
    samples with the same bytes: read it, never modify it."""
    meta = sample.get("_meta")
    if meta is None:
        if "meta.json" not in sample:
            raise CorruptMember(f"{sample.get('__key__')}: no meta.json member")
        data = member_bytes(sample["meta.json"])
        try:
            meta = _shared_meta(data)
        except CorruptMember:  # parse again to name the sample in the error (errors are not memoised)
            decode_meta(data, f"{sample.get('__url__', '?')}:{sample.get('__key__')}/meta.json")
            raise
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


def _member(sample: dict, name: str) -> tuple[bytes, bool]:
    """``(bytes, known complete)`` of member ``name`` (see :func:`gcrafter.data.tario.known_complete`)."""
    try:
        value = sample[name]
    except KeyError:
        raise CorruptMember(f"{sample.get('__key__')}: member {name!r} missing") from None
    return member_bytes(value), known_complete(value)


def _codes(sample: dict, name: str, height: int, width: int) -> np.ndarray:
    codes = decode_depth_png(*_member(sample, name))
    if codes.shape != (height, width):
        raise CorruptMember(f"{sample.get('__key__')}: {name} is {codes.shape}, meta says {(height, width)}")
    return codes


def _zoom_nf(nf: np.ndarray, crop: CoverCrop) -> np.ndarray:
    """Released ``(nfx, nfy)`` (``x/z = nfx * linspace(-1, 1, W)``) after a resize + crop; ``[T, 2]``."""
    sx = (crop.out_w - 1) / max(crop.in_w - 1, 1) / crop.scale_x
    sy = (crop.out_h - 1) / max(crop.in_h - 1, 1) / crop.scale_y
    return nf * np.array([sx, sy])


class BatchBuffer:
    """Preallocated tensors of one batch: ``B`` clips of ``T`` frames at ``h x w``.

    ``rgb`` is stored channels-last ``[B, T, h, w, 3]`` (what OpenCV decodes) and exposed by :meth:`batch`
    as a ``[B, T, 3, h, w]`` view.
    """

    def __init__(self, B: int, T: int, h: int, w: int, priors: bool = False) -> None:
        specs = {"rgb": ((B, T, h, w, 3), torch.uint8), "depth": ((B, T, h, w), torch.float32),
                 "mask": ((B, T, h, w), torch.bool), "K": ((B, T, 4), torch.float32)}
        if priors:
            specs.update(prior_depth=((B, T, h, w), torch.float32), prior_mask=((B, T, h, w), torch.bool),
                         prior_nf=((B, T, 2), torch.float32))
        self.B, self.T = B, T
        self.t = {k: torch.empty(shape, dtype=dtype) for k, (shape, dtype) in specs.items()}
        self.np = {k: v.numpy() for k, v in self.t.items()}
        self.keys: list[str] = [""] * B
        self.size = (h, w)
        self.priors = priors

    def batch(self) -> dict:
        """The batch contract: ``rgb [B, T, 3, h, w]`` uint8 (channels-last view) and the other tensors."""
        out = {k: v for k, v in self.t.items() if k != "rgb"}
        out["rgb"] = self.t["rgb"].permute(0, 1, 4, 2, 3)  # [B, T, 3, h, w]
        out["key"] = list(self.keys)
        return out


def _depth_frames(sample: dict, kind: str, positions: list[int], lut: np.ndarray, crop: CoverCrop,
                  depth: np.ndarray, mask: np.ndarray) -> None:
    """Decode ``NNN.<kind>`` of ``positions`` frame by frame into ``depth [T, h, w]`` (float32, 0 = invalid:
    codes through ``lut``, then :func:`resample_depth` by ``crop``) and ``mask [T, h, w]``, in place."""
    identity = is_identity(crop)
    for t, p in enumerate(positions):
        codes = _codes(sample, member(p, kind), crop.in_h, crop.in_w)  # [H, W] uint16
        if identity:  # the table's values are finite and >= 0 (0 = invalid): nothing to resample or clean
            np.take(lut, codes, out=depth[t], mode="clip")  # [h, w] (mode "clip": no buffered copy)
        else:
            depth[t] = resample_depth(lut[codes], crop, clean=True)  # [h, w]
        np.greater(depth[t], 0, out=mask[t])


def _normalise(depth: np.ndarray, mask: np.ndarray, scale: float | None) -> float:
    """Divide ``depth [T, h, w]`` by ``scale`` in place; ``scale=None`` uses the mean valid depth. Returns it."""
    if scale is None:
        count = int(np.count_nonzero(mask))
        scale = max(float(torch.from_numpy(depth).sum()) / count, MIN_SCALE) if count else 1.0  # torch: 3x numpy
    np.multiply(depth, np.float32(1.0 / scale), out=depth)
    return scale


def decode_into(sample: dict, positions: list[int], buf: BatchBuffer, b: int, zoom: float = 1.0) -> None:
    """Decode frames ``positions`` of a raw sample into row ``b`` of ``buf`` (its ``h x w``, priors if ``buf``
    has them). ``zoom >= 1`` magnifies before the centre crop (random-resize augmentation); ``K`` follows the
    cover-resize + crop exactly. Raises :class:`CorruptMember` (or another decode error) for a broken sample.
    """
    meta = sample_meta(sample)
    H, W = int(meta["height"]), int(meta["width"])
    oh, ow = buf.size
    crop = zoom_crop(H, W, oh, ow, zoom)
    n = len(meta["frame_ids"])
    if len(positions) != buf.T or min(positions) < 0 or max(positions) >= n:
        raise ValueError(f"{sample.get('__key__')}: positions {positions} do not fit T={buf.T} / {n} frames")
    rgb = buf.np["rgb"][b]  # [T, h, w, 3]
    for t, p in enumerate(positions):
        img = decode_rgb_jpeg(*_member(sample, member(p, "rgb.jpg")))
        if img.shape[:2] != (H, W):
            raise CorruptMember(f"{sample.get('__key__')}: frame {p} RGB is {img.shape[:2]}, meta says {(H, W)}")
        rgb[t] = resample_rgb(img, crop)
    dr = meta["depth_range"]
    _depth_frames(sample, "depth.png", positions, depth_lut(*dr), crop, buf.np["depth"][b], buf.np["mask"][b])
    scale = _normalise(buf.np["depth"][b], buf.np["mask"][b], None)
    if len(positions) == 1:  # image mode: 4 numbers, cheaper as floats than through numpy
        buf.np["K"][b, 0] = crop_intrinsics_one(meta["K"][positions[0]], crop)
    else:
        buf.np["K"][b] = crop_intrinsics_np(np.asarray([meta["K"][p] for p in positions], np.float64), crop)
    if buf.priors:
        prior = meta["prior"]
        pr = prior["depth_range"]
        _depth_frames(sample, "prior.png", positions, depth_lut(*pr), crop, buf.np["prior_depth"][b],
                      buf.np["prior_mask"][b])
        _normalise(buf.np["prior_depth"][b], buf.np["prior_mask"][b], scale)
        buf.np["prior_nf"][b] = _zoom_nf(np.asarray([prior["nf"][p] for p in positions], np.float64), crop)
    buf.keys[b] = f"{meta['dataset']}/{meta['sequence']}/{clip_start(sample) + positions[0]:06d}"


def decode_window(sample: dict, positions: list[int], out_size: tuple[int, int] | None = None, zoom: float = 1.0,
                  priors: bool = False) -> dict:
    """One clip as a batch of one (``[1, T, ...]`` tensors, ``key`` a one-element list).

    ``out_size = (h, w)`` cover-resizes the stored frames (``None`` keeps them); see :func:`decode_into`.
    """
    meta = sample_meta(sample)
    h, w = out_size if out_size is not None else (int(meta["height"]), int(meta["width"]))
    buf = BatchBuffer(1, len(positions), h, w, priors)
    decode_into(sample, positions, buf, 0, zoom)
    return buf.batch()
