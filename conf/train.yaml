# Root config. Usage: python train.py +experiment=NAME [preset=quickstart] [key=value ...]
# Groups: one per swappable concern. Experiments (conf/experiment) are diffs that pick a model and fill
# `stage`; presets (conf/preset) swap the size of everything (tiny CPU quickstart vs full).
defaults:
  - paths: default
  - svd: full
  - pmap_vae: released
  - unet: depthcrafter      # UNet stages: starting UNet and default online prior (quickstart: tiny)
  - data: mix
  - model: null
  - trainer: default
  - logger: tensorboard
  - callbacks: default
  - hydra: default
  - preset: full
  - _self_

seed: 42
# Predecessor stage: a run directory, an export directory, `auto` (the newest run of `stage.previous`
# made with the same preset, under paths.output_root) or null (train from scratch / pretrained only).
init_from: auto
# Continue an interrupted run: its run directory (checkpoints/last.ckpt is used).
resume: null

# Filled by the experiment: what the stage is and how long it trains, for the full and the quickstart preset.
stage:
  name: no_experiment   # set by the experiment
  previous: null
  max_steps: ???
  batch_size: ???         # the global batch of one optimiser step (the paper's figure), whatever the device
                          # count: per device x devices x nodes x accumulation (gcrafter.batch_plan; preset: batch)
  frames: ???             # clip length range [T_min, T_max]; [1, 1] = image mode
  val_every: 1000         # optimiser steps between validations (and checkpoints), every stage
  max_per_device: null    # per-device memory cap: more gradient accumulation, never a smaller global batch
  precision: 32-true      # the stage's precision on GPUs (trainer.precision=null); the CPU trains in 32-true.
                          # fp32 for the VAE stages: log-depth and mask heads and the losses (docs/training_choices.md)
  quickstart:             # the same keys for preset=quickstart (tiny models, 64x128 synthetic data, 2 CPU cores)
    max_steps: ???
    batch_size: ???
    frames: ???
    val_every: ???
    max_per_device: null
