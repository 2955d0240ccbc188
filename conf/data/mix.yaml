# The paper's 14 training datasets, mixed with weights proportional to their frame counts (thousands of
# frames, supplementary Table "overview of the training datasets"). Build each with
# `python -m data_prep build NAME --root RAW --out ${paths.data_dir}`. In clip mode the image datasets
# (manifest "video": false) are left out automatically.
_target_: gcrafter.data.datamodule.ShardDataModule
_convert_: all
root: ${paths.data_dir}
datasets:
  3dkenburns: 76
  dynamic_replica: 145
  gta_sfm: 19
  hypersim: 75
  irs: 103
  matrixcity: 452
  midair: 357
  mvs_synth: 12
  spring: 5
  structured3d: 71
  synthia: 178
  tartanair: 306
  urbansyn: 7
  vkitti2: 43
mode: auto                      # image iff num_frames == [1, 1]
num_frames: ${stage.frames}
batch_size: ${stage.batch_size}
num_workers: 8
frames_per_clip: 4
resolution: null                # stored 320x640
random_resize: [1.0, 1.5]       # random zoom + centre crop (the paper's random-resize augmentation)
representation: decoupled
robust_disparity: false
epoch_batches: 1000
shuffle_buffer: 16
seed: ${seed}
split: train
val_split: val
val_clips: 2
val_frames: null
val_batch_size: null
priors: auto
build_synthetic: null
