"""EDM training objective (paper eq. unet_loss): ``mean_b lambda(sigma_b) * mean((D - z_pmap)^2)``.

Noise levels and the weight ``lambda(sigma)`` are :mod:`gcrafter.models.edm`'s.
"""

from __future__ import annotations

import torch

from gcrafter.models.edm import edm_weight

from ._reduce import prefixed

__all__ = ["edm_loss"]


def edm_loss(
    denoised: torch.Tensor, target: torch.Tensor, sigma: torch.Tensor, sigma_data: float = 1.0, prefix: str = "train"
) -> tuple[torch.Tensor, dict]:
    """``mean_b lambda(sigma_b) * mean((D(x; sigma) - z_pmap)^2)``.

    ``denoised``, ``target``: ``[B, ...]``; ``sigma [B]``. Metrics: the loss and the unweighted MSE.
    """
    per_sample = ((denoised - target) ** 2).flatten(1).mean(1)  # [B]
    weight = edm_weight(sigma.to(per_sample.dtype), sigma_data)  # [B]
    loss = (weight * per_sample).mean()
    return loss, prefixed(prefix, edm=loss, mse=per_sample.mean())
