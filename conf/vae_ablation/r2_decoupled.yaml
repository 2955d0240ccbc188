# @package _global_
# Table 4 row 2: decoupled representation [imap, log z], L_ms, no temporal layers, latent alignment.
vae_ablation_name: r2_decoupled
model:
  representation: decoupled
  use_ms: true
  temporal: false
  latent_alignment: true
