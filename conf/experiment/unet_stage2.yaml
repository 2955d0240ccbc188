# @package _global_
# python train.py +experiment=unet_stage2 [preset=quickstart] [model.variant=determ] [init_from=DIR]
defaults:
  - override /model: unet_stage2
stage:
  name: unet_stage2
  previous: unet_stage1
  max_steps: 30000
  batch_size: 8
  frames: [1, 110]
  val_every: 1000
  quickstart:
    max_steps: 20
    batch_size: 1
    frames: [2, 8]
    val_every: 10
callbacks:
  visuals:                      # grids + point cloud (+ a disparity video when moviepy is installed)
    _target_: gcrafter.tasks.unet_visuals.UNetVisualizer
    every_n_steps: ${trainer.val_check_interval}
    tag: visuals
