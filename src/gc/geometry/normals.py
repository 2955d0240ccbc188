"""Surface normals from point maps."""

from __future__ import annotations

import torch

__all__ = ["points_to_normals"]


def points_to_normals(
    points: torch.Tensor, mask: torch.Tensor | None = None, eps: float = 1e-12
) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals ``[..., H, W, 3]`` and their validity ``[..., H, W]`` from points ``[..., H, W, 3]``.

    Central differences where both neighbours exist (one-sided at the border), oriented towards the
    camera (``n . p <= 0``). A normal is valid where the pixel and the neighbours used are valid.
    """
    if mask is None:
        mask = torch.isfinite(points).all(-1) & (points[..., 2] > 0)
    p = torch.where(mask[..., None], points, torch.zeros_like(points))
    m = mask.to(points.dtype)

    def shift(t: torch.Tensor, dim: int, step: int) -> torch.Tensor:
        # t[..., i + step, ...] along dim, replicated at the border
        n = t.shape[dim]
        idx = torch.arange(n, device=t.device) + step
        return t.index_select(dim, idx.clamp(0, n - 1))

    # rows are dim -3 of points (-2 of mask), columns dim -2 (-1 of mask)
    right, left = shift(p, -2, 1), shift(p, -2, -1)
    down, up = shift(p, -3, 1), shift(p, -3, -1)
    m_r, m_l = shift(m, -1, 1), shift(m, -1, -1)
    m_d, m_u = shift(m, -2, 1), shift(m, -2, -1)
    # prefer the central difference, fall back to one side
    dx = torch.where((m_r * m_l)[..., None] > 0, right - left, torch.where(m_r[..., None] > 0, right - p, p - left))
    dy = torch.where((m_d * m_u)[..., None] > 0, down - up, torch.where(m_d[..., None] > 0, down - p, p - up))
    n = torch.cross(dy, dx, dim=-1)  # [..., H, W, 3]
    norm = n.norm(dim=-1, keepdim=True)
    valid = mask & ((m_r + m_l) > 0) & ((m_d + m_u) > 0) & (norm[..., 0] > eps)
    n = n / norm.clamp_min(eps)
    flip = (n * p).sum(-1, keepdim=True) > 0
    n = torch.where(flip, -n, n)
    return torch.where(valid[..., None], n, torch.zeros_like(n)), valid


