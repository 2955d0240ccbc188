"""Networks (plain nn.Modules): point-map VAE, SVD VAE loader, UNet wrapper, EDM preconditioning, priors."""

from .point_map_vae import PointMapVAE, representation_channels
from .svd_vae import TINY_SVD_VAE_CONFIG, load_svd_vae
