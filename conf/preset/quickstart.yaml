# @package _global_
# Tiny randomly initialised real architectures, procedural synthetic shards (built on first use),
# and a CPU trainer sized to finish in minutes on a laptop CPU. Nothing is downloaded.
defaults:
  - override /svd: tiny
  - override /pmap_vae: tiny
  - override /unet: tiny
  - override /data: synthetic
  - override /trainer: quickstart
preset_name: quickstart
batch:
  max_per_device: ${stage.quickstart.max_per_device}
data:  # the quickstart's clip lengths and global batch, whichever data= is chosen
  num_frames: ${stage.quickstart.frames}
  batch_size: ${stage.quickstart.batch_size}
trainer:  # the quickstart's run length, whichever trainer= is chosen (e.g. trainer=ddp trainer.accelerator=cpu)
  max_steps: ${stage.quickstart.max_steps}
  val_check_interval: ${stage.quickstart.val_every}
  limit_val_batches: 2
  log_every_n_steps: 5
