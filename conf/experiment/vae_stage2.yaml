# @package _global_
# python train.py +experiment=vae_stage2 [preset=quickstart] [init_from=RUN_DIR|EXPORT_DIR]
defaults:
  - override /model: vae_stage2
stage:
  name: vae_stage2
  previous: vae_stage1
  max_steps: 20000
  batch_size: 8            # global (paper: 8 on 8 GPUs)
  frames: [1, 8]
  max_per_device: 1        # one clip of up to 8 frames per GPU, as in the paper
  quickstart:              # tiny models, 64x128 synthetic clips, 2 CPU cores: a few minutes
    max_steps: 40
    batch_size: 1
    frames: [2, 4]
    val_every: 20
data:
  representation: ${model.representation}   # the DataModule's targets in the VAE's representation
