# @package _global_
# Table 4 row 1: cuboid representation [x/z, y/z, log z], L_ms, no temporal layers, latent alignment.
vae_ablation_name: r1_cuboid
model:
  representation: cuboid
  use_ms: true
  temporal: false
  latent_alignment: true
