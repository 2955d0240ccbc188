"""Per-frame point-map and depth errors with the released evaluation protocol (GeometryCrafter eval.py).

Point protocol (Table 1): one least-squares scale per video over all xyz of GT-valid pixels of every
frame (optionally weighted by ``1 / (z_gt + 1e-6)``, the weight multiplying both sides), then per pixel
``Rel^p = ||s p - p_gt|| / max(||p_gt||, 1e-2)`` and ``delta^p = [Rel^p < 0.25]``. Depth: a separate
z-only scale, ``Rel^d = |s d - d_gt| / max(|d_gt|, 1e-2)`` and
``delta^d = [max(|d| / max(|d_gt|, 1e-2), |d_gt| / max(|d|, 1e-2)) < 1.25]``.
Affine depth protocol (Table 2): scale and shift on z (or on disparity for disparity predictions, then
inverted), clipped to ``[1e-3, max_depth]``, over GT pixels with ``1e-3 < z_gt < max_depth``.
Every per-frame value is the mean over that frame's valid pixels; frames without a valid pixel are
flagged in ``valid`` (and excluded by the averaging), never NaN.
"""

from __future__ import annotations

import torch

from gcrafter.geometry import lstsq_scale, lstsq_scale_shift

__all__ = ["affine_depth_errors", "depth_frame_errors", "point_frame_errors", "point_map_errors"]

DELTA_P = 0.25
DELTA_D = 1.25
EPS = 1e-2


def _frame_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over each frame's valid pixels: ``[T, H, W]`` -> ``[T]`` (0 for empty frames)."""
    m = mask.to(values.dtype)
    return (values * m).sum((-1, -2)) / m.sum((-1, -2)).clamp_min(1.0)


def point_frame_errors(points: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Aligned points ``[T, H, W, 3]`` vs GT -> per-frame ``(Rel^p [T], delta^p [T])``."""
    rel = (points - gt).norm(dim=-1) / gt.norm(dim=-1).clamp_min(EPS)  # [T, H, W]
    return _frame_mean(rel, mask), _frame_mean((rel < DELTA_P).to(rel.dtype), mask)


def depth_frame_errors(depth: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Aligned depth ``[T, H, W]`` vs GT -> per-frame ``(Rel^d [T], delta^d [T])``."""
    rel = (depth - gt).abs() / gt.abs().clamp_min(EPS)  # [T, H, W]
    ratio = torch.maximum(depth.abs() / gt.abs().clamp_min(EPS), gt.abs() / depth.abs().clamp_min(EPS))
    return _frame_mean(rel, mask), _frame_mean((ratio < DELTA_D).to(rel.dtype), mask)


def point_map_errors(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, use_weight: bool = False
) -> dict[str, torch.Tensor]:
    """Released point protocol for one video.

    ``pred``, ``gt``: ``[T, H, W, 3]``; ``mask [T, H, W]`` (GT validity; the predicted mask is ignored, as
    released). Returns per-frame ``rel_p, delta_p, rel_d, delta_d`` ``[T]``, ``valid [T]`` (frames with a
    valid pixel) and the two fitted scales. Computed in float64.
    """
    pred, gt = pred.double(), gt.double()
    mask = mask.bool() & torch.isfinite(gt).all(-1) & torch.isfinite(pred).all(-1)
    weight = 1.0 / (gt[..., 2:3] + 1e-6) if use_weight else None  # [T, H, W, 1]
    scale_p = lstsq_scale(pred, gt, mask[..., None], weight)
    rel_p, delta_p = point_frame_errors(pred * scale_p, gt, mask)
    scale_d = lstsq_scale(pred[..., 2:3], gt[..., 2:3], mask[..., None], weight)
    rel_d, delta_d = depth_frame_errors(pred[..., 2] * scale_d, gt[..., 2], mask)
    return {
        "rel_p": rel_p, "delta_p": delta_p, "rel_d": rel_d, "delta_d": delta_d,
        "valid": mask.flatten(1).any(1), "scale_p": scale_p, "scale_d": scale_d,
    }


def affine_depth_errors(
    pred: torch.Tensor,
    gt_depth: torch.Tensor,
    mask: torch.Tensor,
    max_depth: float,
    space: str = "depth",
    use_weight: bool = False,
    min_pixels: int = 10,
) -> dict[str, torch.Tensor]:
    """Released affine protocol for one video (``eval_depth.py``).

    ``pred [T, H, W]``: depth (``space="depth"``, scale+shift on z, optionally 1/z-weighted) or disparity
    (``space="disparity"``: clipped at 1e-3, scale+shift against ``1 / (z_gt + 1e-7)``, clipped, inverted).
    Returns per-frame ``rel_d, delta_d``, ``valid [T]`` and ``degenerate``: as released, a video with fewer
    than ``min_pixels`` valid pixels scores 0 on both metrics (every frame counted).
    """
    if space not in ("depth", "disparity"):
        raise ValueError(f"space must be 'depth' or 'disparity', got {space!r}")
    pred, gt_depth = pred.double(), gt_depth.double()
    mask = mask.bool() & (gt_depth > 1e-3) & (gt_depth < max_depth) & torch.isfinite(pred)
    T = pred.shape[0]
    if int(mask.sum()) < min_pixels:
        zeros = pred.new_zeros(T)
        return {"rel_d": zeros, "delta_d": zeros, "valid": torch.ones(T, dtype=torch.bool), "degenerate": True}
    if space == "disparity":
        disp = pred.clamp_min(1e-3)
        s, t = lstsq_scale_shift(disp, 1.0 / (gt_depth + 1e-7), mask)
        depth = (1.0 / (disp * s + t).clamp_min(1e-3)).clamp(1e-3, max_depth)
    else:
        weight = 1.0 / (gt_depth + 1e-6) if use_weight else None
        s, t = lstsq_scale_shift(pred, gt_depth, mask, weight)
        depth = (pred * s + t).clamp(1e-3, max_depth)
    rel_d, delta_d = depth_frame_errors(depth, gt_depth, mask)
    return {"rel_d": rel_d, "delta_d": delta_d, "valid": mask.flatten(1).any(1), "degenerate": False}
