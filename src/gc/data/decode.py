"""Decode the chosen frames of shard samples into batch tensors (the batch contract), in two steps.

Only the frames of the chosen window are decoded (a sample's other members stay bytes). In the worker,
:func:`decode_into` decodes RGB JPEGs with OpenCV and resamples them to the batch size, computes ``K``, and
decodes depth PNGs only to their uint16 codes, handed over with the clip's code factors and crop
(``batch["depth_codes"]``: 2 bytes a pixel instead of 5, and no depth work on the worker's CPU). On the
training device, :func:`finish_depth` turns codes into float32 depth, resamples it by the mask-aware rule
of :func:`gcrafter.data.resample.resample_depth_frames` (bilinear on a smooth surface, never blending
across a depth edge or with an invalid pixel; the mask is the nearest sample's) and divides each clip by its
shared scale, the mean valid z over its frames (the rule of :func:`gcrafter.geometry.clip_scale`), so the
16-bit codec is the only loss of precision. Priors, when present, go the same way and are divided by the
same factor.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch

from gcrafter.geometry import CoverCrop, clip_scale

from . import codec
from .resample import crop_intrinsics_np, crop_intrinsics_one, resample_depth_frames, resample_rgb, zoom_crop
from .tario import known_complete, member_bytes

__all__ = ["BatchBuffer", "clip_start", "decode_into", "decode_window", "finish_depth", "has_priors", "sample_meta"]


@functools.lru_cache(maxsize=1024)
def _shared_meta(data: bytes) -> dict:
    """``meta.json`` bytes -> parsed, validated meta, memoised: a resampled shard's clips are seen many times."""
    return codec.decode_meta(data)


def sample_meta(sample: dict) -> dict:
    """Parsed, validated ``meta.json`` of a raw sample (cached in the sample as ``_meta``). Shared between
    samples with the same bytes: read it, never modify it."""
    meta = sample.get("_meta")
    if meta is None:
        if "meta.json" not in sample:
            raise codec.CorruptMember(f"{sample.get('__key__')}: no meta.json member")
        data = member_bytes(sample["meta.json"])
        try:
            meta = _shared_meta(data)
        except codec.CorruptMember:  # parse again to name the sample in the error (errors are not memoised)
            codec.decode_meta(data, f"{sample.get('__url__', '?')}:{sample.get('__key__')}/meta.json")
            raise
        sample["_meta"] = meta
    return meta


def clip_start(sample: dict) -> int:
    """Position of the clip's first frame in its sequence, from ``__key__ = "<sequence>/<start:06d>"``."""
    key = sample.get("__key__", "")
    try:
        return int(key.rsplit("/", 1)[1])
    except (IndexError, ValueError) as exc:
        raise codec.CorruptMember(f"__key__ {key!r} is not '<sequence>/<start:06d>'") from exc


def has_priors(sample: dict, positions: list[int]) -> bool:
    """True when ``meta.prior`` and every ``NNN.prior.png`` of ``positions`` are present."""
    return "prior" in sample_meta(sample) and all(codec.member(p, "prior.png") in sample for p in positions)


def _member(sample: dict, name: str) -> tuple[bytes, bool]:
    """``(bytes, known complete)`` of member ``name`` (see :func:`gcrafter.data.tario.known_complete`)."""
    try:
        value = sample[name]
    except KeyError:
        raise codec.CorruptMember(f"{sample.get('__key__')}: member {name!r} missing") from None
    return member_bytes(value), known_complete(value)


def _zoom_nf(nf: np.ndarray, crop: CoverCrop) -> np.ndarray:
    """Released ``(nfx, nfy)`` (``x/z = nfx * linspace(-1, 1, W)``) after a resize + crop; ``[T, 2]``."""
    sx = (crop.out_w - 1) / max(crop.in_w - 1, 1) / crop.scale_x
    sy = (crop.out_h - 1) / max(crop.in_h - 1, 1) / crop.scale_y
    return nf * np.array([sx, sy])


class BatchBuffer:
    """One batch of ``B`` clips of ``T`` frames at ``h x w``, as the worker hands it over.

    ``rgb`` is stored channels-last ``[B, T, h, w, 3]`` (what OpenCV decodes) and exposed by :meth:`batch`
    as a ``[B, T, 3, h, w]`` view. Depth (and priors) stay codes: per clip ``[T, H, W]`` at the stored size
    (uint16 bits in an int16 tensor), its ``[2, 256]`` code factors (:func:`depth_factors`) and its crop.
    """

    def __init__(self, B: int, T: int, h: int, w: int, priors: bool = False) -> None:
        specs = {"rgb": ((B, T, h, w, 3), torch.uint8), "K": ((B, T, 4), torch.float32),
                 "factors": ((B, 2, 256), torch.float32)}
        if priors:
            specs.update(prior_nf=((B, T, 2), torch.float32), prior_factors=((B, 2, 256), torch.float32))
        self.B, self.T = B, T
        self.t = {k: torch.empty(shape, dtype=dtype) for k, (shape, dtype) in specs.items()}
        self.np = {k: v.numpy() for k, v in self.t.items()}
        self.codes: dict[str, list] = {k: [None] * B for k in ("depth", "prior")}  # per clip: [T, H, W] int16
        self.crops: list[tuple | None] = [None] * B  # per clip: CoverCrop fields
        self.keys: list[str] = [""] * B
        self.size = (h, w)
        self.priors = priors
        self.mixed = False  # clips stored at different sizes: their codes go over as a list

    def rows(self, kind: str, b: int, H: int, W: int) -> torch.Tensor:
        """Where clip ``b``'s codes of ``kind`` go: row ``b`` of one ``[B, T, H, W]`` tensor sized by the first
        clip's stored size (one tensor to hand over), or a tensor of its own for a clip stored at another."""
        if kind not in self.t:
            self.t[kind] = torch.empty((self.B, self.T, H, W), dtype=torch.int16)
        shared = self.t[kind]
        if shared.shape[2:] == (H, W):
            return shared[b]
        self.mixed = True
        return torch.empty((self.T, H, W), dtype=torch.int16)

    def batch(self, n: int | None = None) -> dict:
        """The first ``n`` clips (default all): ``rgb [n, T, 3, h, w]`` uint8 (channels-last view), ``K``, ``key``,
        ``prior_nf`` with priors, and ``depth_codes`` (what :func:`finish_depth` turns into ``depth``, ``mask``
        and the prior tensors)."""
        n = self.B if n is None else n
        codes = self.codes if self.mixed else self.t  # the clips' own tensors when their stored sizes differ
        raw = {"depth": codes["depth"][:n], "crop": self.crops[:n], "factors": self.t["factors"][:n]}
        out = {"rgb": self.t["rgb"][:n].permute(0, 1, 4, 2, 3), "K": self.t["K"][:n], "key": self.keys[:n]}
        if self.priors:
            out["prior_nf"] = self.t["prior_nf"][:n]
            raw.update(prior=codes["prior"][:n], prior_factors=self.t["prior_factors"][:n])
        out["depth_codes"] = raw
        return out


def _frame_codes(sample: dict, kind: str, positions: list[int], out: torch.Tensor) -> torch.Tensor:
    """uint16 codes of ``NNN.<kind>`` of ``positions`` into ``out [T, H, W]`` (int16 holding the bits)."""
    view = out.numpy().view(np.uint16)  # [T, H, W]
    for t, p in enumerate(positions):
        codes = codec.decode_depth_png(*_member(sample, codec.member(p, kind)))
        if codes.shape != view.shape[1:]:
            raise codec.CorruptMember(f"{sample.get('__key__')}: frame {p} {kind} is {codes.shape}, meta says {view.shape[1:]}")
        view[t] = codes
    return out


def _depths(codes, factors: torch.Tensor, crops: list) -> torch.Tensor:
    """Codes (``[B, T, H, W]`` or a list of ``[T, H, W]``; int16 holding uint16 bits), ``factors [B, 2, 256]``
    and crops -> resampled float32 depth ``[B, T, h, w]``, 0 = invalid."""
    out = []
    for c, f, crop in zip(codes, factors, crops):
        z = codec.factor_lut(f).index_select(0, (c.to(torch.int32) & 0xFFFF).reshape(-1)).view(c.shape)  # [T, H, W] float32
        out.append(resample_depth_frames(z, CoverCrop(*crop)))  # [T, h, w]
    return torch.stack(out)


def finish_depth(batch: dict) -> dict:
    """Replace ``batch["depth_codes"]`` (see :class:`BatchBuffer`) by ``depth [B, T, h, w]`` float32 (one
    scale per clip: mean valid z = 1, 0 = invalid), ``mask [B, T, h, w]`` and, with priors, ``prior_depth``
    and ``prior_mask`` (divided by the clip's depth scale), on the device the codes are on. In place."""
    raw = batch.pop("depth_codes")
    depth = _depths(raw["depth"], raw["factors"], raw["crop"])  # [B, T, h, w]
    mask = depth > 0  # [B, T, h, w]
    scale = clip_scale(depth, mask)[:, None, None, None]  # [B, 1, 1, 1] mean valid z of each clip
    batch["depth"], batch["mask"] = depth / scale, mask
    if "prior" in raw:
        prior = _depths(raw["prior"], raw["prior_factors"], raw["crop"])  # [B, T, h, w]
        batch["prior_depth"], batch["prior_mask"] = prior / scale, prior > 0
    return batch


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
        img = codec.decode_rgb_jpeg(*_member(sample, codec.member(p, "rgb.jpg")))
        if img.shape[:2] != (H, W):
            raise codec.CorruptMember(f"{sample.get('__key__')}: frame {p} RGB is {img.shape[:2]}, meta says {(H, W)}")
        rgb[t] = resample_rgb(img, crop)
    buf.codes["depth"][b] = _frame_codes(sample, "depth.png", positions, buf.rows("depth", b, H, W))
    buf.np["factors"][b] = codec.depth_factors(*meta["depth_range"])
    buf.crops[b] = dataclasses.astuple(crop)
    if len(positions) == 1:  # image mode: 4 numbers, cheaper as floats than through numpy
        buf.np["K"][b, 0] = crop_intrinsics_one(meta["K"][positions[0]], crop)
    else:
        buf.np["K"][b] = crop_intrinsics_np(np.asarray([meta["K"][p] for p in positions], np.float64), crop)
    if buf.priors:
        prior = meta["prior"]
        buf.codes["prior"][b] = _frame_codes(sample, "prior.png", positions, buf.rows("prior", b, H, W))
        buf.np["prior_factors"][b] = codec.depth_factors(*prior["depth_range"])
        buf.np["prior_nf"][b] = _zoom_nf(np.asarray([prior["nf"][p] for p in positions], np.float64), crop)
    buf.keys[b] = f"{meta['dataset']}/{meta['sequence']}/{clip_start(sample) + positions[0]:06d}"


def decode_window(sample: dict, positions: list[int], out_size: tuple[int, int] | None = None, zoom: float = 1.0,
                  priors: bool = False) -> dict:
    """One clip as a finished batch of one (``[1, T, ...]`` tensors, ``key`` a one-element list).

    ``out_size = (h, w)`` cover-resizes the stored frames (``None`` keeps them); see :func:`decode_into`.
    """
    meta = sample_meta(sample)
    h, w = out_size if out_size is not None else (int(meta["height"]), int(meta["width"]))
    buf = BatchBuffer(1, len(positions), h, w, priors)
    decode_into(sample, positions, buf, 0, zoom)
    return finish_depth(buf.batch())
