# @package _global_
# python train.py +experiment=unet_stage1 [preset=quickstart] [model.variant=determ] [prior=none] [init_from=DIR]
defaults:
  - override /model: unet_stage1
stage:
  name: unet_stage1
  previous: vae_stage2
  max_steps: 40000
  batch_size: 8
  frames: [1, 25]
  val_every: 1000
  quickstart:
    max_steps: 30
    batch_size: 2
    frames: [1, 4]
    val_every: 15
