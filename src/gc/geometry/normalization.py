"""Shared-scale normalisation of clips: one factor for every frame of a clip."""

from __future__ import annotations

import torch

__all__ = ["clip_scale", "normalize_clip_scale"]


def clip_scale(depth: torch.Tensor, mask: torch.Tensor, frame_dims: int = 1, min_scale: float = 1e-3) -> torch.Tensor:
    """Mean valid depth over the last ``frame_dims + 2`` dims of ``depth [..., T, H, W]``; ``[...]``.

    The released prior normalisation (``normalize_point_map``): masked mean of z, clipped at ``min_scale``;
    1.0 for a clip with no valid pixel.
    """
    dims = tuple(range(-(frame_dims + 2), 0))
    m = mask.to(depth.dtype)
    count = m.sum(dim=dims)
    mean = (torch.where(mask, depth, torch.zeros_like(depth))).sum(dim=dims) / count.clamp_min(1.0)
    return torch.where(count > 0, mean.clamp_min(min_scale), torch.ones_like(mean))


def normalize_clip_scale(
    points: torch.Tensor, mask: torch.Tensor, frame_dims: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Divide points ``[..., T, H, W, 3]`` by :func:`clip_scale` of their z; returns ``(points, scale [...])``."""
    scale = clip_scale(points[..., 2], mask, frame_dims)
    shape = scale.shape + (1,) * (frame_dims + 3)
    return points / scale.reshape(shape), scale
