# @package _global_
# Table 4 row 4 (the released configuration): decoupled, L_ms, temporal layers, latent alignment.
vae_ablation_name: r4_full
model:
  representation: decoupled
  use_ms: true
  temporal: true
  latent_alignment: true
