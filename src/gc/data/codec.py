"""Shard schema v1 codec: member names, keys, the uint16 log-depth PNG, RGB JPEG and ``meta.json``.

Depth codes (DESIGN.md): ``0`` = invalid; a code ``q`` in ``[1, 65535]`` means
``z = dmin * exp((q - 1) / 65534 * ln(dmax / dmin))`` with ``[dmin, dmax]`` the clip's valid range
(``meta.depth_range``; ``meta.prior.depth_range`` for prior members). The relative step is
``ln(dmax / dmin) / 65534`` (1.4e-4 over 0.1-1000 m, so the rounding error is below 7.1e-5).
Both the writer (``data_prep``) and the training pipeline use this module.
"""

from __future__ import annotations

import json
import math
import re

import cv2
import numpy as np

from gcrafter.geometry.cameras import intrinsics_ok
from gcrafter.media.integrity import check_image_bytes

__all__ = [
    "JPEG_QUALITY",
    "MAX_CODE",
    "META_KEYS",
    "PNG_COMPRESSION",
    "SCHEMA_VERSION",
    "CorruptMember",
    "clip_key",
    "decode_depth",
    "decode_depth_png",
    "decode_meta",
    "decode_rgb_jpeg",
    "depth_factors",
    "depth_lut",
    "depth_range",
    "encode_depth",
    "encode_depth_png",
    "encode_meta",
    "encode_rgb_jpeg",
    "factor_lut",
    "member",
    "validate_meta",
]

SCHEMA_VERSION = 1
MAX_CODE = 65535
JPEG_QUALITY = 95
PNG_COMPRESSION = 3
META_KEYS = ("schema", "dataset", "sequence", "frame_ids", "height", "width", "K", "metric", "depth_range", "video")
_KEY_RE = re.compile(r"^[A-Za-z0-9_\-/]+$")
_BYTE_STEPS = np.arange(256, dtype=np.float64)  # one byte of a uint16 code


class CorruptMember(ValueError):
    """A member of a shard sample cannot be decoded (bad bytes, wrong dtype or shape)."""


def member(index: int, kind: str) -> str:
    """Member name of frame ``index`` (``kind`` in ``rgb.jpg``, ``depth.png``, ``prior.png``): ``"007.rgb.jpg"``."""
    if not 0 <= index <= 999:
        raise ValueError(f"frame index {index} out of the schema's 3-digit range 000-999 (clip too long)")
    return f"{index:03d}.{kind}"


def clip_key(sequence: str, start: int) -> str:
    """``__key__`` of a clip: ``"<sequence>/<start:06d>"``; the sequence must be dot-free ``[A-Za-z0-9_-/]``."""
    if not sequence or not _KEY_RE.match(sequence) or sequence.startswith("/") or sequence.endswith("/"):
        raise ValueError(
            f"sequence name {sequence!r} is not usable in a WebDataset __key__: expected [A-Za-z0-9_-/] "
            "without dots or leading/trailing '/' (use data_prep.readers.safe_name)"
        )
    return f"{sequence}/{start:06d}"


def depth_range(depth: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """``(dmin, dmax)`` of the valid (``mask`` and finite, > 0) pixels of ``depth [..., H, W]``; (1, 1) if none."""
    valid = mask & np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return 1.0, 1.0
    values = depth[valid]
    return float(values.min()), float(values.max())


def _log_ratio(dmin: float, dmax: float) -> float:
    if not (math.isfinite(dmin) and math.isfinite(dmax) and 0 < dmin <= dmax):
        raise ValueError(f"depth_range must satisfy 0 < dmin <= dmax (finite), got [{dmin}, {dmax}]")
    return math.log(dmax / dmin)


def encode_depth(depth: np.ndarray, mask: np.ndarray, dmin: float, dmax: float) -> np.ndarray:
    """Depth ``[..., H, W]`` (any unit) -> uint16 codes; 0 where ``mask`` is False or depth is not positive/finite.

    Values outside ``[dmin, dmax]`` are clamped to the range.
    """
    ratio = _log_ratio(dmin, dmax)
    valid = mask & np.isfinite(depth) & (depth > 0)
    codes = np.zeros(depth.shape, dtype=np.uint16)
    if not valid.any():
        return codes
    z = depth[valid].astype(np.float64)
    if ratio == 0.0:
        q = np.ones_like(z)
    else:
        q = 1.0 + np.rint((np.log(z) - math.log(dmin)) / ratio * (MAX_CODE - 1))
    codes[valid] = np.clip(q, 1, MAX_CODE).astype(np.uint16)
    return codes


def depth_factors(dmin: float, dmax: float) -> np.ndarray:
    """``[2, 256]`` float32 ``(hi, lo)``: a code ``q`` decodes to ``hi[q // 256] * lo[q % 256]`` (``q > 0``).

    ``dmin * exp(r * (q - 1))`` (``r`` the code step) split into two 256-entry float64 exponentials: 512
    ``exp`` instead of 65536, relative error below 2e-7. :func:`depth_lut` tabulates it; the training
    loader hands the factors to the device, which decodes there.
    """
    step = _log_ratio(dmin, dmax) / (MAX_CODE - 1)
    hi = np.exp(step * (256.0 * _BYTE_STEPS - 1.0)) * dmin  # [256] float64: q // 256, with the "- 1" of q - 1
    return np.stack([hi, np.exp(step * _BYTE_STEPS)]).astype(np.float32)  # [2, 256]


def depth_lut(dmin: float, dmax: float) -> np.ndarray:
    """Code -> depth table ``[65536]`` float32 (``lut[0] = 0``): decoding is ``lut[codes]``."""
    return factor_lut(depth_factors(dmin, dmax))


def factor_lut(factors):
    """:func:`depth_factors` ``[2, 256]`` (numpy or torch, any device) -> the ``[65536]`` table, ``lut[0] = 0``."""
    out = (factors[0][:, None] * factors[1][None, :]).reshape(-1)  # [65536]
    out[0] = 0.0
    return out


def decode_depth(codes: np.ndarray, dmin: float, dmax: float) -> np.ndarray:
    """uint16 codes ``[..., H, W]`` -> float32 depth, 0 where invalid (code 0)."""
    if codes.dtype != np.uint16:
        raise CorruptMember(f"depth codes must be uint16, got {codes.dtype}")
    return depth_lut(dmin, dmax)[codes]


def encode_depth_png(codes: np.ndarray) -> bytes:
    """uint16 ``[H, W]`` -> lossless 16-bit greyscale PNG bytes."""
    if codes.dtype != np.uint16 or codes.ndim != 2:
        raise ValueError(f"depth PNG needs uint16 [H, W], got {codes.dtype} {codes.shape}")
    ok, buf = cv2.imencode(".png", codes, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
    if not ok:
        raise ValueError("cv2.imencode failed to write a depth PNG")
    return buf.tobytes()


def _complete(data: bytes, what: str) -> None:
    """:class:`CorruptMember` when ``data`` is not a complete image (a JPEG without its end marker, a PNG chunk
    failing its CRC): libjpeg and libpng would decode such bytes partly, grey rows and all, with a warning
    on stderr only (:func:`gcrafter.media.integrity.check_image_bytes`)."""
    reason = check_image_bytes(data)
    if reason is not None:
        raise CorruptMember(f"{what} ({len(data)} bytes) is not complete: {reason}")


def decode_depth_png(data: bytes, known_complete: bool = False) -> np.ndarray:
    """16-bit PNG bytes -> uint16 ``[H, W]``; :class:`CorruptMember` for incomplete, undecodable or
    non-16-bit data. ``known_complete``: the bytes were already found complete (a CRC-checked member of a
    shard index, :func:`gcrafter.data.tario.known_complete`), so the structure is not walked again."""
    if not known_complete:
        _complete(data, "depth PNG")
    arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if len(data) else None
    if arr is None:
        raise CorruptMember(f"undecodable depth PNG ({len(data)} bytes)")
    if arr.dtype != np.uint16 or arr.ndim != 2:
        raise CorruptMember(f"depth PNG must be 16-bit greyscale, got {arr.dtype} {arr.shape}")
    return arr


def encode_rgb_jpeg(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """uint8 RGB ``[H, W, 3]`` -> JPEG bytes (quality 95 by default)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"RGB JPEG needs uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("cv2.imencode failed to write a JPEG")
    return buf.tobytes()


def decode_rgb_jpeg(data: bytes, known_complete: bool = False) -> np.ndarray:
    """JPEG bytes -> uint8 RGB ``[H, W, 3]``; :class:`CorruptMember` if incomplete or undecodable
    (``known_complete``: as for :func:`decode_depth_png`)."""
    if not known_complete:
        _complete(data, "RGB JPEG")
    arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR_RGB) if len(data) else None
    if arr is None or arr.ndim != 3:
        raise CorruptMember(f"undecodable RGB JPEG ({len(data)} bytes)")
    return arr


def encode_meta(meta: dict) -> bytes:
    """``meta.json`` bytes (sorted keys, compact, UTF-8, strict JSON: no NaN / Infinity) after
    :func:`validate_meta`."""
    validate_meta(meta)
    try:
        return json.dumps(meta, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except ValueError as exc:  # a non-finite number outside the keys validate_meta checks
        raise ValueError(f"meta of {meta.get('sequence')!r}: {exc} (meta.json is strict JSON)") from exc


def decode_meta(data: bytes, where: str = "meta.json") -> dict:
    """Parse and validate ``meta.json`` bytes; :class:`CorruptMember` names ``where`` on failure."""
    try:
        meta = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise CorruptMember(f"{where}: not valid JSON ({exc})") from exc
    try:
        validate_meta(meta)
    except ValueError as exc:
        raise CorruptMember(f"{where}: {exc}") from exc
    return meta


def validate_meta(meta: dict) -> None:
    """Raise ``ValueError`` naming the first missing or inconsistent key of a schema-v1 ``meta.json``."""
    if not isinstance(meta, dict):
        raise ValueError(f"meta must be a JSON object, got {type(meta).__name__}")
    for k in META_KEYS:
        if k not in meta:
            raise ValueError(f"meta key {k!r} missing (schema v1 keys: {', '.join(META_KEYS)})")
    if meta["schema"] != SCHEMA_VERSION:
        raise ValueError(f"meta 'schema' is {meta['schema']!r}, this code reads schema {SCHEMA_VERSION}")
    n = len(meta["frame_ids"])
    if n < 1 or n > 1000:
        raise ValueError(f"meta 'frame_ids' must list 1-1000 frames, got {n}")
    if len(meta["K"]) != n or any(len(k) != 4 for k in meta["K"]):
        raise ValueError(f"meta 'K' must hold one [fx, fy, cx, cy] per frame ({n}), got {len(meta['K'])}")
    if not intrinsics_ok(meta["K"]):
        t = next(t for t, k in enumerate(meta["K"]) if not intrinsics_ok(k))
        raise ValueError(f"meta 'K' of frame {t} must be finite with fx, fy > 0 (pixels), got {meta['K'][t]}")
    dr = meta["depth_range"]
    if len(dr) != 2 or not (0 < dr[0] <= dr[1] < math.inf):
        raise ValueError(f"meta 'depth_range' must be [dmin, dmax] with 0 < dmin <= dmax, finite, got {dr}")
    if "prior" in meta:
        prior = meta["prior"]
        for k in ("depth_range", "nf", "model"):
            if k not in prior:
                raise ValueError(f"meta 'prior' lacks key {k!r} (expected depth_range, nf, model)")
        if len(prior["nf"]) != n:
            raise ValueError(f"meta 'prior.nf' must hold one [nfx, nfy] per frame ({n}), got {len(prior['nf'])}")
