# UNet stage 1 starts from DepthCrafter's UNet (8 input channels: noisy + video latent); conv_in is widened
# with zero weights for the prior latent. Local folder only (nothing is downloaded):
#   unet.pretrained=/path/to/DepthCrafter/unet  or the GCRAFTER_DEPTHCRAFTER_UNET environment variable.
# Also picks the default online prior of the full preset (MoGe v1, used for clips without stored priors).
defaults:
  - /prior@_global_.prior: moge
pretrained: ${oc.env:GCRAFTER_DEPTHCRAFTER_UNET,null}
tiny: null
