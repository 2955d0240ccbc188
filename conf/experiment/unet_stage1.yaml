# @package _global_
# python train.py +experiment=unet_stage1 [preset=quickstart] [model.variant=determ] [prior=none] [init_from=DIR]
defaults:
  - override /model: unet_stage1
stage:
  name: unet_stage1
  previous: vae_stage2
  max_steps: 40000
  batch_size: 8            # global (paper: 8 on 8 GPUs)
  max_per_device: 1        # one clip per GPU (stage 2: up to 110 frames); fewer devices accumulate
  lr:                      # model.optimizer.lr: the preset's (conf/model/unet_stage1.yaml)
    full: 1.0e-5           # the paper's, for the pretrained 1.5 B UNet
    quickstart: 1.0e-3     # a freshly initialised tiny UNet learns visibly in a few dozen steps
  precision: bf16-mixed    # the 1.5 B UNet in bf16 autocast on GPUs; its loss in fp32 (docs/training_choices.md)
  frames: [1, 25]
  quickstart:
    max_steps: 30
    batch_size: 2
    frames: [1, 4]
    val_every: 15
callbacks:
  first_val:
    _target_: gcrafter.tasks.monitoring.FirstValidation
  visuals:                      # grids + point cloud (+ a disparity video when moviepy is installed)
    _target_: gcrafter.tasks.unet_visuals.UNetVisualizer     # every_n_steps: conf/callbacks/default.yaml
    tag: visuals
