# @package _global_
# Table 5 row 1: per-frame prior, point-map VAE trained WITHOUT latent alignment (no L_identity), e.g. the
# r5_no_alignment run of the VAE ablation sweep: vae_no_alignment=<vae_stage2 multirun dir>/r5_no_alignment
# (+sweep=unet_ablation declares the key; a single run: +vae_no_alignment=DIR, or model.vae_from=DIR).
unet_ablation_name: r1_no_alignment
model:
  vae_from: ${vae_no_alignment}
