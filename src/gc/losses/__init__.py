"""Losses; each returns ``(loss, metrics)`` with metric names ``<prefix>/<term>``."""

from .edm import edm_loss
from .pointmap import identity_loss, mask_loss, multiscale_depth_loss, normal_loss, recon_loss
from .vae_objective import VAEObjective, pmap_to_points

__all__ = [
    "edm_loss",
    "identity_loss",
    "mask_loss",
    "multiscale_depth_loss",
    "normal_loss",
    "recon_loss",
    "VAEObjective",
    "pmap_to_points",
]
