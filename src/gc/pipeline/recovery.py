"""Point maps from the point-map VAE outputs (released ``decode_point_map``), chunk by chunk.

The decoder heads give ``imap``, ``log z`` and a mask logit at the processing size. When the input size
differs they are resized back: log-depth through ``exp`` (clamped at 10) bilinearly then ``log`` (the fix of
the released issue #3), the mask logit and imap bilinearly (``use_extract_interp`` = nearest-exact for depth
and mask). Then ``nfx = imap W / sqrt(W^2 + H^2)``, ``nfy = imap H / sqrt(W^2 + H^2)``, valid = logit > 0, and
the focal is pooled: one ``(nfx, nfy)`` for the whole video (``force_fixed_focal``, the demo default) or one
per frame (the benchmark setting). Points: ``x = nfx u z``, ``y = nfy v z``, ``z = exp(min(log z, 10))`` with
kornia's normalised pixel-centre grid ``u, v`` in [-1, 1].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = [
    "FocalAccumulator",
    "intrinsics_from_nf",
    "kornia_grid",
    "nf_maps",
    "points_from_nf",
    "pool_focal_fixed",
    "pool_focal_per_frame",
    "resize_decoded",
]


def kornia_grid(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """kornia ``create_meshgrid(H, W, normalized_coordinates=True)`` ``[1, H, W, 2]`` = ``(u, v)``.

    Same float operations as kornia 0.7 (``(linspace(0, W-1, W) / (W-1) - 0.5) * 2``), so the released grid
    is reproduced bit for bit; equal to :func:`gcrafter.geometry.ray_uv` up to rounding.
    """
    xs = torch.linspace(0, width - 1, width, device=device, dtype=dtype)
    ys = torch.linspace(0, height - 1, height, device=device, dtype=dtype)
    xs = (xs / (width - 1) - 0.5) * 2 if width > 1 else xs * 0.0
    ys = (ys / (height - 1) - 0.5) * 2 if height > 1 else ys * 0.0
    grid = torch.stack(torch.meshgrid([xs, ys], indexing="ij"), dim=-1)  # [W, H, 2]
    return grid.permute(1, 0, 2).unsqueeze(0)  # [1, H, W, 2]


def resize_decoded(
    imap: torch.Tensor, log_z: torch.Tensor, mask: torch.Tensor, height: int, width: int, nearest: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Resize decoder outputs ``[n, 1, h, w]`` to ``height x width`` as released."""
    size = (height, width)
    if nearest:
        log_z = F.interpolate(log_z, size, mode="nearest-exact")
        mask = F.interpolate(mask, size, mode="nearest-exact")
    else:
        log_z = F.interpolate(log_z.clamp_max(10).exp(), size, mode="bilinear", align_corners=False).log()
        mask = F.interpolate(mask, size, mode="bilinear", align_corners=False)
    imap = F.interpolate(imap, size, mode="bilinear", align_corners=False)
    return imap, log_z, mask


def nf_maps(imap: torch.Tensor) -> torch.Tensor:
    """``imap [n, 1, H, W]`` -> ``(nfx, nfy)`` maps ``[n, 2, H, W]`` (released operation order)."""
    H, W = imap.shape[-2], imap.shape[-1]
    diag = math.sqrt(W**2 + H**2)
    return torch.cat([imap * W / diag, imap * H / diag], dim=1)


def pool_focal_fixed(nf: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """One masked-mean ``(nfx, nfy)`` ``[2]`` over all frames and pixels: ``nf [T, 2, H, W]``, ``valid [T, H, W]``."""
    v = valid.float()
    nfx = (nf[:, 0] * v).mean() / (v.mean() + 1e-4)
    nfy = (nf[:, 1] * v).mean() / (v.mean() + 1e-4)
    return torch.tensor([nfx, nfy], device=nf.device)


def pool_focal_per_frame(nf: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Per-frame masked-mean ``(nfx, nfy)`` ``[T, 2]``."""
    v = valid.float()
    den = v.mean(dim=[-1, -2]) + 1e-4
    nfx = (nf[:, 0] * v).mean(dim=[-1, -2]) / den
    nfy = (nf[:, 1] * v).mean(dim=[-1, -2]) / den
    return torch.stack([nfx, nfy], dim=-1)  # [T, 2]


class FocalAccumulator:
    """Streams :func:`pool_focal_fixed` over chunks (float64 sums; equal to it up to float rounding)."""

    def __init__(self) -> None:
        self.sx = 0.0
        self.sy = 0.0
        self.sv = 0.0
        self.n = 0

    def update(self, nf: torch.Tensor, valid: torch.Tensor) -> None:
        v = valid.double()
        self.sx += float((nf[:, 0].double() * v).sum())
        self.sy += float((nf[:, 1].double() * v).sum())
        self.sv += float(v.sum())
        self.n += v.numel()

    def result(self) -> torch.Tensor:
        if self.n == 0:
            raise RuntimeError("FocalAccumulator.result: no frames were added")
        den = self.sv / self.n + 1e-4
        return torch.tensor([self.sx / self.n / den, self.sy / self.n / den], dtype=torch.float32)


def points_from_nf(nf: torch.Tensor, log_z: torch.Tensor) -> torch.Tensor:
    """Point maps ``[n, H, W, 3]`` from ``nf`` (``[n, 2]`` pooled or ``[n, 2, H, W]`` per pixel) and ``log z [n, 1, H, W]``."""
    H, W = log_z.shape[-2], log_z.shape[-1]
    grid = kornia_grid(H, W, log_z.device, log_z.dtype).permute(0, 3, 1, 2)  # [1, 2, H, W]
    if nf.dim() == 2:
        nf = nf[:, :, None, None]  # [n, 2, 1, 1]
    pm = torch.cat([nf * grid, log_z], dim=1).permute(0, 2, 3, 1)  # [n, H, W, 3]
    xy, z = pm.split([2, 1], dim=-1)
    z = torch.exp(torch.clamp_max(z, 10))
    return torch.cat([xy * z, z], dim=-1)


def intrinsics_from_nf(nf: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel intrinsics ``K [n, 4] = (fx, fy, cx, cy)`` that reproduce the point map exactly.

    With ``u = -1 + 2 j / (W - 1)`` over pixel centres, ``x/z = nfx u = (j - cx) / fx`` gives
    ``fx = (W - 1) / (2 nfx)``, ``cx = (W - 1) / 2`` (and the same for ``y``). ``nf [n, 2]``.
    """
    nf = nf.double()
    fx = (width - 1) / (2 * nf[:, 0])
    fy = (height - 1) / (2 * nf[:, 1])
    cx = torch.full_like(fx, (width - 1) / 2)
    cy = torch.full_like(fy, (height - 1) / 2)
    return torch.stack([fx, fy, cx, cy], dim=-1).float()  # [n, 4]
