# Point-map VAE stage 1: residual encoder + decoder from scratch on RGB-D images (paper: AdamW 1e-4, 40K it).
# Networks are built inside the task from the plain config nodes below.
_target_: gcrafter.tasks.vae.VAEStage1Task
svd: ${svd}
pmap_vae: ${pmap_vae}
# Table 4 ablation axes (conf/vae_ablation/ sets them per row)
representation: decoupled      # decoupled [imap, log z] (released) | cuboid [x/z, y/z, log z]; pmap_vae channels follow it
use_ms: true                   # multi-scale depth loss L_ms
temporal: true                 # decoder temporal layers (false: purely per-frame decoder, temporal layers frozen off)
latent_alignment: true         # L_identity (frozen SVD decoder of z_pmap vs the normalised disparity)
lambda_n: 1.0                  # weight of L_n (not published)
lambda_mask: 1.0               # weight of L_mask (not published)
ms_alphas: [2, 4, 8, 16]       # L_ms patch grids (H and W must be divisible by each)
latent: mode                   # mode (posterior mean, as inference) | sample
gradient_checkpointing: true   # 8 images of 320x640 per GPU in fp32: 165 GiB without, 27 GiB with (docs/scale.md)
max_skipped_batches: 100       # non-finite batches tolerated before the run stops
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-4
  weight_decay: 0.01
scheduler:                     # fixed learning rate (paper); swap _target_ for a warm-up or decay
  _target_: torch.optim.lr_scheduler.ConstantLR
  _partial_: true
  factor: 1.0
  total_iters: 0
