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
callbacks:
  visuals:                      # grids + point cloud (+ a disparity video when moviepy is installed)
    _target_: gcrafter.tasks.unet_visuals.UNetVisualizer
    every_n_steps: ${trainer.val_check_interval}
    tag: visuals
