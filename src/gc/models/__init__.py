"""Networks (plain nn.Modules): point-map VAE, SVD VAE loader, UNet wrapper, EDM preconditioning, priors."""

from .edm import EDMDenoiser, svd_scheduler
from .point_map_vae import PointMapVAE, representation_channels
from .priors import GeometryPrior, get_prior
from .svd_vae import load_svd_vae
from .unet import UNetSpatioTemporalConditionModelVid2vid, load_unet, widen_conv_in
