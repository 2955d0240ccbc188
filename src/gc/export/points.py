"""Which pixels of a point map become points of an exported cloud, and their colours (PLY and GLB alike).

Colours are sRGB-encoded uint8 as the video stores them (PLY viewers and the 4D viewer show these bytes as
they are); glTF's ``COLOR_0`` is linear light, so GLB exports pass them through :func:`srgb_to_linear_uint8`.
"""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["colors_to_uint8", "srgb_to_linear_uint8", "valid_points"]

log = logging.getLogger(__name__)


def colors_to_uint8(colors: np.ndarray) -> np.ndarray:
    """``colors [..., 3]`` uint8 (kept) or floats in [0, 1] (clipped, rounded) -> uint8 ``[..., 3]``."""
    col = np.asarray(colors)
    if col.dtype == np.uint8:
        return col
    return (np.clip(col.astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _srgb_decode(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1): encoded values in [0, 1] -> linear light in [0, 1]."""
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


_SRGB_TO_LINEAR = (_srgb_decode(np.arange(256) / 255.0) * 255.0 + 0.5).astype(np.uint8)  # [256] lookup table


def srgb_to_linear_uint8(colors: np.ndarray) -> np.ndarray:
    """sRGB colours ``[..., 3]`` (as :func:`colors_to_uint8` takes them) -> linear-light uint8 ``[..., 3]``, the
    colour space of glTF's ``COLOR_0`` (sRGB 128 -> 55; 0 and 255 stay)."""
    return _SRGB_TO_LINEAR[colors_to_uint8(colors)]


def valid_points(
    points: np.ndarray, colors: np.ndarray | None = None, mask: np.ndarray | None = None, who: str = "export"
) -> tuple[np.ndarray, np.ndarray | None]:
    """``points [..., 3]`` where ``mask`` is True and every coordinate is finite -> ``(xyz [N, 3] float32,
    rgb [N, 3] uint8 or None)``; ``colors [..., 3]`` as in :func:`colors_to_uint8`, one per point. Non-finite
    points (inside the mask, or anywhere without one) are dropped with a counted warning."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)  # [P, 3]
    keep = np.isfinite(pts).all(axis=1)
    if mask is not None:
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape[0] != pts.shape[0]:
            raise ValueError(f"{who}: {pts.shape[0]} points but {m.shape[0]} mask values")
        dropped = int((m & ~keep).sum())
        keep &= m
    else:
        dropped = int((~keep).sum())
    if dropped:
        log.warning("%s: %d points are not finite (NaN or inf); left out", who, dropped)
    if colors is None:
        return pts[keep], None
    col = np.asarray(colors).reshape(-1, 3)
    if col.shape[0] != pts.shape[0]:
        raise ValueError(f"{who}: {pts.shape[0]} points but {col.shape[0]} colours")
    return pts[keep], colors_to_uint8(col[keep])
