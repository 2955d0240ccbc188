# Tiny random SVD-layout UNet (as diffusers' SVD tests) for the quickstart; cross_attention_dim follows the
# tiny CLIP encoder. Keys override gcrafter.models.unet.tiny_unet_config. Default online prior: the
# simulated `synthetic` prior made from ground truth (no MoGe needed).
defaults:
  - /prior@_global_.prior: synthetic
pretrained: null
tiny:
  block_out_channels: [32, 64]
  layers_per_block: 1
  num_attention_heads: [2, 4]
