"""Point-map VAE losses (paper supps/losses): L_recon, L_n, L_ms, L_mask, L_identity.

Each returns ``(loss, metrics)``; metric names are ``<prefix>/<term>``. Empty masks give a zero loss,
never NaN.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from gcrafter.geometry import points_to_normals

from ._reduce import masked_mean, prefixed

__all__ = ["identity_loss", "mask_loss", "multiscale_depth_loss", "normal_loss", "recon_loss"]


def recon_loss(
    pred_pmap: torch.Tensor, gt_pmap: torch.Tensor, mask: torch.Tensor, prefix: str = "train"
) -> tuple[torch.Tensor, dict]:
    """L1 per point channel over valid pixels, summed over channels.

    ``pred_pmap``, ``gt_pmap``: ``[B, T, C, H, W]`` (decoupled ``[imap, log z]``: the paper's L_recon;
    cuboid ``[x/z, y/z, log z]``); ``mask [B, T, H, W]``. Metrics: ``recon_<channel index>``.
    """
    err = (pred_pmap - gt_pmap).abs()  # [B, T, C, H, W]
    m = mask[:, :, None]  # [B, T, 1, H, W]
    per_channel = [masked_mean(err[:, :, c : c + 1], m) for c in range(err.shape[2])]
    loss = torch.stack(per_channel).sum()
    names = ["imap", "logz"] if len(per_channel) == 2 else [f"ch{c}" for c in range(len(per_channel))]
    return loss, prefixed(prefix, recon=loss, **{f"recon_{n}": v for n, v in zip(names, per_channel)})


def normal_loss(
    pred_points: torch.Tensor, gt_points: torch.Tensor, mask: torch.Tensor, prefix: str = "train"
) -> tuple[torch.Tensor, dict]:
    """``mean(1 - n . n_hat)`` over pixels whose GT normal is valid. Points ``[..., H, W, 3]``, mask ``[..., H, W]``."""
    n_gt, valid = points_to_normals(gt_points, mask)
    n_pred, _ = points_to_normals(pred_points, mask)
    cos = (n_gt * n_pred).sum(-1)  # [..., H, W]
    loss = masked_mean(1.0 - cos, valid)
    return loss, prefixed(prefix, normal=loss)


def multiscale_depth_loss(
    pred: torch.Tensor,
    gt: torch.Tensor,
    mask: torch.Tensor,
    alphas: tuple[int, ...] = (2, 4, 8, 16),
    prefix: str = "train",
) -> tuple[torch.Tensor, dict]:
    """L_ms: mean-removed L1 inside non-overlapping ``W/alpha x H/alpha`` patches, summed over ``alphas``.

    ``pred``, ``gt``: depth-like maps ``[..., H, W]`` (the VAE uses log z); ``mask [..., H, W]``. Each patch's
    masked mean is removed from prediction and ground truth before the L1; per alpha the loss is the
    mean over valid pixels. ``H`` and ``W`` must be divisible by every alpha.
    """
    H, W = pred.shape[-2:]
    lead = pred.shape[:-2]
    total = pred.new_zeros(())
    terms = {}
    m = mask.to(pred.dtype)
    for a in alphas:
        if H % a or W % a:
            raise ValueError(f"multiscale_depth_loss: image {H}x{W} is not divisible by alpha={a}")
        shape = (*lead, a, H // a, a, W // a)  # [..., rows of patches, ph, cols of patches, pw]
        p, g, mk = pred.reshape(shape), gt.reshape(shape), m.reshape(shape)
        count = mk.sum(dim=(-3, -1), keepdim=True).clamp_min(1.0)
        p_mean = (p * mk).sum(dim=(-3, -1), keepdim=True) / count
        g_mean = (g * mk).sum(dim=(-3, -1), keepdim=True) / count
        err = ((p - p_mean) - (g - g_mean)).abs()
        term = masked_mean(err, mk > 0)
        terms[f"ms_{a}"] = term
        total = total + term
    return total, prefixed(prefix, ms=total, **terms)


def mask_loss(pred_mask: torch.Tensor, mask: torch.Tensor, prefix: str = "train") -> tuple[torch.Tensor, dict]:
    """L2 between the mask head output ``[..., H, W]`` and the GT mask as ``{-1, +1}`` targets (valid where > 0)."""
    target = mask.to(pred_mask.dtype) * 2.0 - 1.0
    loss = F.mse_loss(pred_mask, target)
    acc = ((pred_mask > 0) == mask).float().mean()
    return loss, prefixed(prefix, mask=loss, mask_acc=acc)


def identity_loss(decoded: torch.Tensor, target_disp: torch.Tensor, prefix: str = "train") -> tuple[torch.Tensor, dict]:
    """L_identity: MSE between the frozen SVD decoder's output of z_pmap and the normalised disparity.

    ``decoded``: ``[B, T, 3, H, W]`` (each RGB channel compared) or ``[B, T, H, W]``; ``target_disp [B, T, H, W]``.
    """
    target = target_disp[:, :, None].expand_as(decoded) if decoded.dim() == target_disp.dim() + 1 else target_disp
    loss = F.mse_loss(decoded, target)
    return loss, prefixed(prefix, identity=loss)
