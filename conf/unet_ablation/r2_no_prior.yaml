# @package _global_
# Table 5 row 2: latent alignment, NO per-frame geometry prior (8-channel diff UNet, no prior latent).
defaults:
  - override /prior: none
unet_ablation_name: r2_no_prior
