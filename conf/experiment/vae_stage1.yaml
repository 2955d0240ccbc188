# @package _global_
# python train.py +experiment=vae_stage1 [preset=quickstart]
defaults:
  - override /model: vae_stage1
stage:
  name: vae_stage1
  max_steps: 40000
  batch_size: 64           # global (paper: 64 on 8 GPUs)
  frames: [1, 1]           # RGB-D images
  max_per_device: 8        # the paper's 8 images per GPU at 320x640; fewer devices accumulate
  quickstart:              # tiny models, 64x128 synthetic frames, 2 CPU cores: a few minutes
    max_steps: 100
    batch_size: 2
    frames: [1, 1]
    val_every: 25
data:
  representation: ${model.representation}   # the DataModule's targets in the VAE's representation
