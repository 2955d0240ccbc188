"""Closed-form least-squares alignment of predictions to ground truth (scale, or scale and shift).

Weights multiply both sides of the system (the released ``lstsq`` with ``--use_weight``), so the squared
residual is weighted by ``w^2``.
"""

from __future__ import annotations

import torch

__all__ = ["lstsq_scale", "lstsq_scale_shift"]


def lstsq_scale(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Scalar ``s`` minimising ``sum_mask (w * (s * pred - gt))^2``.

    ``pred``, ``gt``: ``[N, ...]`` with ``mask`` broadcastable to them (e.g. ``[T, H, W, 1]`` for xyz); the
    fit runs over every element (all coordinates) selected by the mask. Returns a 0-d tensor (1.0 when
    nothing is valid).
    """
    m = mask.expand_as(pred).to(pred.dtype)
    w2 = m if weight is None else m * weight.expand_as(pred).to(pred.dtype) ** 2
    den = (w2 * pred * pred).sum()
    num = (w2 * pred * gt).sum()
    return torch.where(den > 0, num / den.clamp_min(torch.finfo(pred.dtype).tiny), torch.ones_like(den))


def lstsq_scale_shift(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(s, t)`` minimising ``sum_mask (w * (s * pred + t - gt))^2``; ``(1, 0)`` when degenerate."""
    m = mask.expand_as(pred).to(pred.dtype)
    w2 = m if weight is None else m * weight.expand_as(pred).to(pred.dtype) ** 2
    a = (w2 * pred * pred).sum()
    b = (w2 * pred).sum()
    c = w2.sum()
    d = (w2 * pred * gt).sum()
    e = (w2 * gt).sum()
    det = a * c - b * b
    ok = det.abs() > 1e-12 * (a * c).abs().clamp_min(1e-30)
    s = torch.where(ok, (c * d - b * e) / torch.where(ok, det, torch.ones_like(det)), torch.ones_like(det))
    t = torch.where(ok, (a * e - b * d) / torch.where(ok, det, torch.ones_like(det)), torch.zeros_like(det))
    return s, t
