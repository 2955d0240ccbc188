# @package _global_
# Tiny randomly initialised real architectures, procedural synthetic shards (built on first use),
# and a CPU trainer sized to finish in minutes on 2 cores. Nothing is downloaded.
defaults:
  - override /svd: tiny
  - override /pmap_vae: tiny
  - override /unet: tiny
  - override /data: synthetic
  - override /trainer: quickstart
preset_name: quickstart
