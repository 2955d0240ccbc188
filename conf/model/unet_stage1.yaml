# UNet stage 1: the whole UNet on clips of 1-25 frames (paper: lr 1e-5, batch 8, 40K it), from DepthCrafter's
# UNet (unet group). The point-map VAE comes from init_from (auto: the newest finished vae_stage2 run).
_target_: gcrafter.tasks.unet.UNetStage1Task
svd: ${svd}
unet: ${unet}
prior: ${prior}                # online prior for clips without stored priors; prior=none is the no-prior ablation
variant: diff                  # diff (EDM diffusion, 12 input channels) | determ (one-shot, 8 input channels)
vae_from: null                 # latent-alignment ablation: a VAE run/export dir replacing init_from's point_map_vae
use_stored_priors: true        # use the shards' NNN.prior.png members when present
p_mean: 0.7                    # EDM: log sigma ~ N(p_mean, p_std^2)
p_std: 1.6
val_steps: 5                   # Euler steps of the validation sampler (SVD Karras sigmas)
gradient_checkpointing: true   # 25 frames of 320x640 in bf16-mixed: ~80 GiB without (docs/scale.md)
chunk_size: 16                 # frames per chunk of the frozen encoders
decode_chunk_size: 8           # validation decodes in temporal chunks of 8 frames, as inference (released default)
robust_disparity: ${data.robust_disparity}   # make_targets disparity normalisation when the batch has no targets
max_skipped_batches: 100
latent_space: point_map         # point_map (released) | disparity (Table 3: no point-map VAE; conf/unet_ablation/r4_no_pmap_vae)
disparity_max_depth: 100.0      # disparity: depth cap of val/rel_d, val/delta_d (units of the clip's mean depth)
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: ${stage.lr.${preset_name}}   # the experiment's stage.lr for this preset (paper: 1e-5)
  weight_decay: 0.01
scheduler:
  _target_: torch.optim.lr_scheduler.ConstantLR
  _partial_: true
  factor: 1.0
  total_iters: 0
