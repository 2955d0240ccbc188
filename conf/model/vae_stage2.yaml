# Point-map VAE stage 2: only the decoder's temporal layers, on clips (paper: 20K it, batch 8, T in [1, 8]).
# Loads stage 1 from init_from (auto: the newest finished vae_stage1 run of the same preset).
defaults:
  - vae_stage1
  - _self_
_target_: gcrafter.tasks.vae.VAEStage2Task
