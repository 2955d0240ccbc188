"""Points and masks from the point-map decoder's heads (the released ``decode_point_map`` recovery)."""

from __future__ import annotations

import torch

from gcrafter.geometry import cuboid_to_points, decoupled_to_points

__all__ = ["heads_to_points", "pooled_imap"]


def pooled_imap(imap: torch.Tensor, valid: torch.Tensor, per_frame: bool = True) -> torch.Tensor:
    """Masked mean of the imap head ``[..., T, H, W]`` over predicted-valid pixels -> ``[..., T, 1, 1]``.

    Released formula ``mean(imap * m) / (mean(m) + 1e-4)``, per frame (``force_fixed_focal=False``) or
    over all frames (``per_frame=False``). A frame (or clip) with no valid pixel falls back to the plain mean.
    """
    dims = (-2, -1) if per_frame else (-3, -2, -1)
    m = valid.to(imap.dtype)
    pooled = (imap * m).mean(dim=dims, keepdim=True) / (m.mean(dim=dims, keepdim=True) + 1e-4)
    fallback = imap.mean(dim=dims, keepdim=True)
    pooled = torch.where(m.sum(dim=dims, keepdim=True) > 0, pooled, fallback)
    return pooled.expand(*imap.shape[:-2], 1, 1) if not per_frame else pooled  # [..., T, 1, 1]


def heads_to_points(
    heads: torch.Tensor, representation: str = "decoupled", per_frame: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Decoder output ``[..., T, C+1, H, W]`` (point channels, then the mask logit) -> points, mask.

    Returns ``points [..., T, H, W, 3]`` and ``mask [..., T, H, W]`` (logit > 0). Decoupled: the imap is
    pooled per frame over the predicted-valid pixels (released ``force_projection=True``,
    ``force_fixed_focal=False`` when ``per_frame``); cuboid: per-pixel ``[x/z, y/z, log z]``.
    """
    mask = heads[..., -1, :, :] > 0  # [..., T, H, W]
    if representation == "decoupled":
        imap = pooled_imap(heads[..., 0, :, :], mask, per_frame)  # [..., T, 1, 1]
        return decoupled_to_points(imap, heads[..., 1, :, :]), mask
    if representation == "cuboid":
        return cuboid_to_points(heads[..., :3, :, :].movedim(-3, -1)), mask
    raise ValueError(f"representation must be 'decoupled' or 'cuboid', got {representation!r}")
