# Tiny random SVD-layout UNet (as diffusers' SVD tests) for the quickstart: gcrafter.models.tiny.unet_config, with
# cross_attention_dim following the tiny CLIP encoder; keys under `tiny` override single values. Default online
# prior: the simulated `synthetic` prior made from ground truth (no MoGe needed).
defaults:
  - /prior@_global_.prior: synthetic
pretrained: null
tiny: {}
