"""Pinhole intrinsics: field of view, resize and crop updates, cover-resize geometry.

Intrinsics are tensors ``K [..., 4] = (fx, fy, cx, cy)`` in pixels of the image they describe, in the
OpenCV convention: the centre of pixel ``(row i, column j)`` has image coordinates ``(u, v) = (j, i)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = [
    "CoverCrop",
    "cover_crop_params",
    "crop_intrinsics",
    "focal_to_fov",
    "fov_to_focal",
    "intrinsics_from_fov",
    "intrinsics_ok",
    "intrinsics_to_matrix",
    "matrix_to_intrinsics",
    "resize_intrinsics",
]


def fov_to_focal(fov: torch.Tensor | float, size: int | float) -> torch.Tensor:
    """Focal length in pixels from a full field of view ``fov`` (radians) across ``size`` pixels."""
    fov = torch.as_tensor(fov, dtype=torch.float64 if isinstance(fov, float) else None)
    return (size / 2.0) / torch.tan(fov / 2.0)


def focal_to_fov(focal: torch.Tensor | float, size: int | float) -> torch.Tensor:
    """Full field of view in radians of ``size`` pixels seen with focal length ``focal`` (pixels)."""
    focal = torch.as_tensor(focal, dtype=torch.float64 if isinstance(focal, float) else None)
    return 2.0 * torch.atan((size / 2.0) / focal)


def intrinsics_from_fov(fov_x: float, width: int, height: int) -> torch.Tensor:
    """``K [4]`` for square pixels, horizontal FoV ``fov_x`` (radians) and a centred principal point."""
    f = (width / 2.0) / math.tan(fov_x / 2.0)
    return torch.tensor([f, f, (width - 1) / 2.0, (height - 1) / 2.0], dtype=torch.float64)


def intrinsics_ok(K) -> bool:
    """True when ``K`` (``(fx, fy, cx, cy)`` in pixels: ``[4]`` or ``[..., 4]``, a tensor, array or nested list)
    is finite with ``fx, fy > 0`` in every row; False also for what is not numbers in rows of 4."""
    try:
        k = torch.as_tensor(K, dtype=torch.float64).reshape(-1, 4)  # [N, 4]
    except (TypeError, ValueError, RuntimeError):
        return False
    return bool(torch.isfinite(k).all() and (k[:, :2] > 0).all())


def intrinsics_to_matrix(K: torch.Tensor) -> torch.Tensor:
    """``K [..., 4]`` -> 3x3 matrices ``[..., 3, 3]``."""
    fx, fy, cx, cy = K.unbind(-1)
    zero, one = torch.zeros_like(fx), torch.ones_like(fx)
    rows = [torch.stack([fx, zero, cx], -1), torch.stack([zero, fy, cy], -1), torch.stack([zero, zero, one], -1)]
    return torch.stack(rows, -2)  # [..., 3, 3]


def matrix_to_intrinsics(M: torch.Tensor) -> torch.Tensor:
    """3x3 matrices ``[..., 3, 3]`` -> ``K [..., 4]`` (skew is dropped)."""
    return torch.stack([M[..., 0, 0], M[..., 1, 1], M[..., 0, 2], M[..., 1, 2]], -1)


def resize_intrinsics(K: torch.Tensor, scale_x: float, scale_y: float) -> torch.Tensor:
    """Intrinsics after resizing the image by ``(scale_x, scale_y)`` (new size / old size).

    Exact for the pixel-centre convention of resamplers such as OpenCV's and ``align_corners=False``:
    an old coordinate ``u`` lands at ``(u + 0.5) * s - 0.5``.
    """
    s = torch.tensor([scale_x, scale_y, scale_x, scale_y], dtype=K.dtype, device=K.device)
    shift = torch.tensor([0.0, 0.0, 0.5 * scale_x - 0.5, 0.5 * scale_y - 0.5], dtype=K.dtype, device=K.device)
    return K * s + shift


def crop_intrinsics(K: torch.Tensor, x0: float, y0: float) -> torch.Tensor:
    """Intrinsics after cropping the image so that old pixel ``(x0, y0)`` becomes ``(0, 0)``."""
    shift = torch.tensor([0.0, 0.0, -x0, -y0], dtype=K.dtype, device=K.device)
    return K + shift


@dataclass(frozen=True)
class CoverCrop:
    """Resize ``in_h x in_w`` to ``(resized_h, resized_w)``, then crop ``[y0:y0+out_h, x0:x0+out_w]``."""

    in_h: int
    in_w: int
    resized_h: int
    resized_w: int
    y0: int
    x0: int
    out_h: int
    out_w: int

    @property
    def scale_x(self) -> float:
        return self.resized_w / self.in_w

    @property
    def scale_y(self) -> float:
        return self.resized_h / self.in_h

    def apply_to_intrinsics(self, K: torch.Tensor) -> torch.Tensor:
        """``K [..., 4]`` of the input image -> ``K`` of the output image."""
        return crop_intrinsics(resize_intrinsics(K, self.scale_x, self.scale_y), self.x0, self.y0)


def cover_crop_params(in_h: int, in_w: int, out_h: int, out_w: int) -> CoverCrop:
    """Smallest aspect-preserving resize that covers ``out_h x out_w``, then a centre crop.

    The resized size is rounded up so that it never falls short of the output by a pixel; the scale
    used for the intrinsics is the realised ``resized / input`` per axis.
    """
    if min(in_h, in_w, out_h, out_w) <= 0:
        raise ValueError(f"cover_crop_params: sizes must be positive, got input {in_h}x{in_w}, output {out_h}x{out_w}")
    s = max(out_h / in_h, out_w / in_w)
    rh = max(out_h, round(in_h * s))
    rw = max(out_w, round(in_w * s))
    return CoverCrop(in_h, in_w, rh, rw, (rh - out_h) // 2, (rw - out_w) // 2, out_h, out_w)
