"""EDM training objective (Karras et al. 2022) as used for the UNet (paper eq. unet_loss).

``log sigma ~ N(P_mean, P_std^2)`` with ``P_mean = 0.7``, ``P_std = 1.6``; weight
``lambda(sigma) = (sigma^2 + sigma_data^2) / (sigma * sigma_data)^2`` (``(sigma^2 + 1) / sigma^2`` for
``sigma_data = 1``).
"""

from __future__ import annotations

import torch

from ._reduce import prefixed

__all__ = ["edm_loss", "edm_weight", "sample_log_normal_sigma"]


def sample_log_normal_sigma(
    n: int, p_mean: float = 0.7, p_std: float = 1.6, generator: torch.Generator | None = None, device=None
) -> torch.Tensor:
    """``n`` noise levels ``[n]`` with ``log sigma ~ N(p_mean, p_std^2)``."""
    normal = torch.randn(n, generator=generator, device=generator.device if generator is not None else device)
    return torch.exp(p_mean + p_std * normal).to(device)


def edm_weight(sigma: torch.Tensor, sigma_data: float = 1.0) -> torch.Tensor:
    """``lambda(sigma) = (sigma^2 + sigma_data^2) / (sigma * sigma_data)^2``."""
    return (sigma**2 + sigma_data**2) / (sigma * sigma_data) ** 2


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
