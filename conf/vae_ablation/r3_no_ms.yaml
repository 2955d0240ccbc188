# @package _global_
# Table 4 row 3: decoupled, without L_ms, no temporal layers, latent alignment.
vae_ablation_name: r3_no_ms
model:
  representation: decoupled
  use_ms: false
  temporal: false
  latent_alignment: true
