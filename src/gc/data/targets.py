"""Training targets from a compact batch, computed on the training device.

The batch contract shared by every DataModule and every stage (``B`` clips of ``T`` frames)::

    rgb    uint8   [B, T, 3, H, W]
    depth  float32 [B, T, H, W]    planar z, one shared scale per clip (mean valid z = 1), 0 = invalid
    mask   bool    [B, T, H, W]    valid pixels
    K      float32 [B, T, 4]       (fx, fy, cx, cy) in pixels of these frames
    key    list[str]               "<dataset>/<sequence>/<start>"
    optional priors (UNet stages): prior_depth float32 [B, T, H, W], prior_mask bool [B, T, H, W],
                                    prior_nf float32 [B, T, 2]

Workers ship ``rgb``, ``K`` and depth codes; :func:`gcrafter.data.decode.finish_depth` makes ``depth`` and
``mask`` (and the priors) on the device. Depth stays float32: at 320x640 a float16 step, about 1e-3
relative, is as large as the depth change between neighbouring pixels of a slanted surface, so it would
bend the target normals. :func:`make_targets` turns a batch into float targets.
"""

from __future__ import annotations

import torch

from gcrafter.geometry import (
    depth_to_disparity,
    depth_to_points,
    normalize_disparity,
    points_to_cuboid,
    points_to_decoupled,
)

from .decode import finish_depth

__all__ = ["REPRESENTATIONS", "make_targets", "pmap_channels", "vae_input"]

REPRESENTATIONS = ("decoupled", "cuboid")


def pmap_channels(representation: str) -> int:
    """Point channels of a representation: decoupled ``[imap, log z]`` = 2, cuboid ``[x/z, y/z, log z]`` = 3."""
    if representation not in REPRESENTATIONS:
        raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")
    return 2 if representation == "decoupled" else 3


def vae_input(pmap: torch.Tensor, disp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Residual-encoder input ``[..., C + 2, H, W]`` = ``[pmap channels, disp in [-1,1], mask in {-1,+1}]``.

    ``pmap [..., C, H, W]`` with log z already 0 where invalid; ``disp``, ``mask`` ``[..., H, W]``.
    """
    m = mask.to(pmap.dtype) * 2.0 - 1.0
    return torch.cat([pmap, disp.to(pmap.dtype)[..., None, :, :], m[..., None, :, :]], dim=-3)


def make_targets(
    batch: dict, representation: str = "decoupled", robust_disparity: bool = False, dtype=torch.float32
) -> dict[str, torch.Tensor]:
    """Float targets from a compact batch (see the module docstring).

    Returns ``video [B,T,3,H,W]`` in [-1, 1]; ``points [B,T,H,W,3]``; ``mask [B,T,H,W]``;
    ``pmap [B,T,C,H,W]`` (decoupled ``[imap, log z]`` or cuboid ``[x/z, y/z, log z]``, zeros where invalid);
    ``disp [B,T,H,W]``, disparity normalised to [-1, 1] with one range per clip (invalid = -1);
    ``vae_input [B,T,C+2,H,W]``, the residual encoder's input. A batch still holding ``depth_codes`` is
    finished first (:func:`~gcrafter.data.decode.finish_depth`, in place).
    """
    if "depth_codes" in batch:  # straight from a loader, without the DataModule's device hook
        finish_depth(batch)
    depth = batch["depth"].to(dtype)  # [B, T, H, W]
    mask = batch["mask"].bool() & (depth > 0)
    K = batch["K"].to(dtype)  # [B, T, 4]
    points = depth_to_points(depth, K)  # [B, T, H, W, 3]
    if representation == "decoupled":
        imap, log_z = points_to_decoupled(points, mask, K)  # [B, T, H, W] each
        pmap = torch.stack([imap, log_z], dim=2)  # [B, T, 2, H, W]
    else:
        pmap_channels(representation)
        pmap = points_to_cuboid(points, mask).permute(0, 1, 4, 2, 3)  # [B, T, 3, H, W]
    disp = normalize_disparity(depth_to_disparity(depth, mask), mask, robust=robust_disparity)  # [B, T, H, W]
    video = batch["rgb"].to(dtype) / 127.5 - 1.0  # [B, T, 3, H, W]
    return {
        "video": video,
        "points": points,
        "mask": mask,
        "pmap": pmap,
        "disp": disp,
        "vae_input": vae_input(pmap, disp, mask),
    }
