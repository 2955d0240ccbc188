"""Point-map representations: cuboid ``[x/z, y/z, log z]`` and decoupled ``[imap, log z]``.

Released ray convention (DESIGN.md): ``u``, ``v`` in [-1, 1] over pixel centres (:func:`ray_uv`, kornia's grid); ``x/z = nfx * u``, ``y/z = nfy * v`` with ``nfx = imap * W / D``, ``nfy = imap * H / D`` and
``D = sqrt(W^2 + H^2)``; ``imap = D / (2 f)`` (constant per frame, the paper's theta_diag);
``z = exp(min(log z, 10))``. The principal point is assumed centred.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "LOG_Z_MAX",
    "cuboid_to_points",
    "decoupled_to_points",
    "imap_from_intrinsics",
    "imap_to_nf",
    "nf_from_points",
    "nf_to_points",
    "nf_to_imap",
    "points_to_cuboid",
    "points_to_decoupled",
    "ray_uv",
    "safe_log_depth",
]

LOG_Z_MAX = 10.0  # log-depth clamp of the released decoder, for numerical stability


def ray_uv(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Normalised pixel-centre coordinates ``[H, W, 2]`` = ``(u, v)``, each running from -1 to 1.

    The float operations of kornia 0.7's ``create_meshgrid(H, W, normalized_coordinates=True)``
    (``(linspace(0, W-1, W) / (W-1) - 0.5) * 2``), which the released code uses, so the grid is theirs bit for
    bit; a single row or column sits at 0.
    """
    u = torch.linspace(0, width - 1, width, device=device, dtype=dtype)  # [W]
    v = torch.linspace(0, height - 1, height, device=device, dtype=dtype)  # [H]
    u = (u / (width - 1) - 0.5) * 2 if width > 1 else u * 0.0
    v = (v / (height - 1) - 0.5) * 2 if height > 1 else v * 0.0
    vv, uu = torch.meshgrid(v, u, indexing="ij")  # [H, W] each
    return torch.stack([uu, vv], dim=-1)  # [H, W, 2]


def safe_log_depth(depth: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """``log z`` ``[..., H, W]`` with 0 where ``z <= 0``, non-finite or ``mask`` is False."""
    valid = (depth > 0) & torch.isfinite(depth)
    if mask is not None:
        valid = valid & mask
    return torch.where(valid, torch.log(torch.where(valid, depth, torch.ones_like(depth))), torch.zeros_like(depth))


def imap_from_intrinsics(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``imap [...]`` = ``sqrt(nfx^2 + nfy^2)`` with ``nfx = W / (2 fx)``, ``nfy = H / (2 fy)``.

    For square pixels this is ``sqrt(W^2 + H^2) / (2 f)``. ``K [..., 4]`` in pixels of the ``H x W`` image.
    """
    nfx = width / (2.0 * K[..., 0])
    nfy = height / (2.0 * K[..., 1])
    return torch.sqrt(nfx**2 + nfy**2)


def imap_to_nf(imap: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``imap`` (any shape) -> ``(nfx, nfy)`` of an ``H x W`` image, released convention."""
    diag = math.sqrt(width**2 + height**2)
    return imap * width / diag, imap * height / diag


def nf_to_imap(nfx: torch.Tensor, nfy: torch.Tensor) -> torch.Tensor:
    """``(nfx, nfy)`` -> ``imap = ||(nfx, nfy)||``, the residual encoder's first channel."""
    return torch.sqrt(nfx**2 + nfy**2)


def nf_from_points(xy_over_z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Released per-frame fit of ``(nc, nf)`` from ``x/z, y/z`` maps ``[..., H, W, 2]``.

    ``nc = mean(xy/z)``, ``nf = mean((xy/z - nc) / uv)`` over all pixels (the released
    ``point_map_xy2intrinsic_map``); returns ``(nc [..., 2], nf [..., 2])``. Needs even ``H`` and ``W`` so
    that no normalised coordinate is 0.
    """
    H, W = xy_over_z.shape[-3:-1]
    if H % 2 or W % 2:
        raise ValueError(f"nf_from_points: height and width must be even (no zero ray coordinate), got {H}x{W}")
    uv = ray_uv(H, W, xy_over_z.device, xy_over_z.dtype)  # [H, W, 2]
    nc = xy_over_z.mean(dim=(-3, -2))  # [..., 2]
    nf = ((xy_over_z - nc[..., None, None, :]) / uv).mean(dim=(-3, -2))  # [..., 2]
    return nc, nf


def points_to_cuboid(points: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Points ``[..., H, W, 3]`` -> ``[x/z, y/z, log z]`` ``[..., H, W, 3]`` (zeros where invalid)."""
    z = points[..., 2]
    valid = (z > 0) & torch.isfinite(z)
    if mask is not None:
        valid = valid & mask
    safe_z = torch.where(valid, z, torch.ones_like(z))[..., None]
    xy = torch.where(valid[..., None], points[..., :2] / safe_z, torch.zeros_like(points[..., :2]))
    return torch.cat([xy, safe_log_depth(z, valid)[..., None]], dim=-1)  # [..., H, W, 3]


def cuboid_to_points(cuboid: torch.Tensor) -> torch.Tensor:
    """``[x/z, y/z, log z]`` ``[..., H, W, 3]`` -> points ``[..., H, W, 3]``."""
    z = torch.exp(cuboid[..., 2:3].clamp_max(LOG_Z_MAX))
    return torch.cat([cuboid[..., :2] * z, z], dim=-1)


def points_to_decoupled(
    points: torch.Tensor, mask: torch.Tensor | None = None, K: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Points ``[..., H, W, 3]`` -> ``(imap [..., H, W], log z [..., H, W])``.

    With ``K [..., 4]`` the imap comes from the intrinsics (exact for training targets); without, from the
    released least-squares fit of ``nf`` to ``x/z, y/z``. ``log z`` is 0 where invalid.
    """
    H, W = points.shape[-3:-1]
    cub = points_to_cuboid(points, mask)
    if K is not None:
        imap = imap_from_intrinsics(K.to(points.dtype), H, W)  # [...]
    else:
        _, nf = nf_from_points(cub[..., :2])
        imap = nf_to_imap(nf[..., 0], nf[..., 1])
    imap_map = imap[..., None, None].expand(*imap.shape, H, W)  # [..., H, W]
    return imap_map, cub[..., 2]


def decoupled_to_points(imap: torch.Tensor, log_z: torch.Tensor) -> torch.Tensor:
    """``imap [..., H, W]`` (per-pixel or broadcast) and ``log z [..., H, W]`` -> points ``[..., H, W, 3]``."""
    H, W = log_z.shape[-2:]
    nfx, nfy = imap_to_nf(imap, H, W)
    return nf_to_points(nfx, nfy, log_z)


def nf_to_points(nfx: torch.Tensor, nfy: torch.Tensor, log_z: torch.Tensor) -> torch.Tensor:
    """``(nfx, nfy)`` (``[..., H, W]`` per pixel or broadcastable) and ``log z [..., H, W]`` -> points
    ``[..., H, W, 3]``: ``x = nfx u z``, ``y = nfy v z``, ``z = exp(min(log z, 10))`` (released operation order)."""
    H, W = log_z.shape[-2:]
    uv = ray_uv(H, W, log_z.device, log_z.dtype)  # [H, W, 2]
    z = torch.exp(log_z.clamp_max(LOG_Z_MAX))  # [..., H, W]
    x = nfx * uv[..., 0] * z
    y = nfy * uv[..., 1] * z
    return torch.stack([x, y, z], dim=-1)  # [..., H, W, 3]
