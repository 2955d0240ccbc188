"""Pinhole intrinsics recovered from predicted point maps by least squares.

For every valid pixel ``(u, v)`` (column, row; pixel centres at integers) with point ``(x, y, z)``:
``u = fx * x / z + cx`` and ``v = fy * y / z + cy``. Each axis is a 2-parameter linear fit.
"""

from __future__ import annotations

import torch

from ..geometry import pixel_grid
from ..geometry.cameras import intrinsics_ok

__all__ = ["estimate_intrinsics", "focal_scale_intrinsics"]


def _fit_axis(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor, dims: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted least squares ``b ~ f * a + c`` over ``dims``; returns ``(f, c)``."""
    sw = w.sum(dims)
    sa = (w * a).sum(dims)
    sb = (w * b).sum(dims)
    saa = (w * a * a).sum(dims)
    sab = (w * a * b).sum(dims)
    det = sw * saa - sa * sa
    ok = det > 1e-12 * (sw * saa).clamp_min(1e-30)
    f = torch.where(ok, (sw * sab - sa * sb) / torch.where(ok, det, torch.ones_like(det)), torch.full_like(det, float("nan")))
    c = torch.where(ok, (sb - f * sa) / sw.clamp_min(1e-30), torch.full_like(det, float("nan")))
    return f, c


def estimate_intrinsics(
    point_map: torch.Tensor,
    mask: torch.Tensor | None = None,
    shared: bool = True,
    square: bool = False,
    max_pixels: int = 20000,
) -> torch.Tensor:
    """Least-squares ``K`` from point maps ``[T, H, W, 3]`` (valid where ``mask [T, H, W]`` and ``z > 0``).

    ``shared=True`` fits one ``K`` over all frames and repeats it; otherwise one per frame. ``square``
    forces ``fx = fy`` (joint fit of both axes with separate principal-point offsets). Each frame is
    subsampled to about ``max_pixels`` pixels. Returns ``K [T, 4] = (fx, fy, cx, cy)`` in float64 pixels.
    Raises ``ValueError`` when a frame (or, if shared, the clip) has too few valid points.
    """
    T, H, W, _ = point_map.shape
    step = max(1, int((H * W / max_pixels) ** 0.5))
    pm = point_map[:, ::step, ::step].to(torch.float64)  # [T, h, w, 3]
    u, v = pixel_grid(H, W, dtype=torch.float64)
    u, v = u[::step, ::step], v[::step, ::step]  # [h, w]
    z = pm[..., 2]
    valid = torch.isfinite(pm).all(-1) & (z > 1e-8)
    if mask is not None:
        valid &= mask[:, ::step, ::step].bool()
    zs = torch.where(valid, z, torch.ones_like(z))
    a_x = torch.where(valid, pm[..., 0] / zs, torch.zeros_like(z))  # [T, h, w]
    a_y = torch.where(valid, pm[..., 1] / zs, torch.zeros_like(z))
    w = valid.to(torch.float64)
    ub, vb = u.expand_as(z), v.expand_as(z)
    dims = (0, 1, 2) if shared else (1, 2)
    counts = w.sum(dims)
    if (counts < 10).any():
        bad = "the clip" if shared else f"frame {int((counts < 10).nonzero()[0])}"
        raise ValueError(f"estimate_intrinsics: {bad} has fewer than 10 valid point-map pixels")
    if square:
        # unknowns (f, cx, cy): rows [a_x, 1, 0] -> u and [a_y, 0, 1] -> v, solved by normal equations
        A = torch.stack(
            [
                torch.stack([(w * (a_x**2 + a_y**2)).sum(dims), (w * a_x).sum(dims), (w * a_y).sum(dims)], -1),
                torch.stack([(w * a_x).sum(dims), w.sum(dims), torch.zeros_like(counts)], -1),
                torch.stack([(w * a_y).sum(dims), torch.zeros_like(counts), w.sum(dims)], -1),
            ],
            -2,
        )  # [..., 3, 3]
        rhs = torch.stack([(w * (a_x * ub + a_y * vb)).sum(dims), (w * ub).sum(dims), (w * vb).sum(dims)], -1)
        sol = torch.linalg.solve(A, rhs[..., None])[..., 0]  # [..., 3]
        K = torch.stack([sol[..., 0], sol[..., 0], sol[..., 1], sol[..., 2]], -1)
    else:
        fx, cx = _fit_axis(a_x, ub, w, dims)
        fy, cy = _fit_axis(a_y, vb, w, dims)
        K = torch.stack([fx, fy, cx, cy], -1)
    if not intrinsics_ok(K):
        raise ValueError("estimate_intrinsics: degenerate point map (no spread of x/z or y/z, or non-positive focal)")
    return K.expand(T, 4).clone() if shared else K  # [T, 4]


def focal_scale_intrinsics(K: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``K [..., 4]`` with ``fx, fy`` multiplied by ``scale`` (broadcast), principal point unchanged."""
    return torch.cat([K[..., :2] * scale[..., None], K[..., 2:]], dim=-1)
