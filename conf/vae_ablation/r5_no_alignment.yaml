# @package _global_
# Table 4 row 5: decoupled, L_ms, temporal layers, without latent alignment (no L_identity).
vae_ablation_name: r5_no_alignment
model:
  representation: decoupled
  use_ms: true
  temporal: true
  latent_alignment: false
