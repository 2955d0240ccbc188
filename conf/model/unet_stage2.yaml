# UNet stage 2: only the temporal layers, clips of 1-110 frames, gradient checkpointing (paper: 30K it).
# UNet and point-map VAE from init_from (auto: the newest finished unet_stage1 run, whose export holds both).
defaults:
  - unet_stage1
  - _self_
_target_: gcrafter.tasks.unet.UNetStage2Task
# gradient_checkpointing stays on: 110 frames need per-layer checkpointing to fit one GPU (docs/scale.md)
