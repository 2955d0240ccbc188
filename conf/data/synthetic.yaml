# Quickstart data: the procedural `synthetic` shards under ${paths.data_dir}/synthetic, built on first use
# (same as `python -m data_prep synthetic --out ${paths.data_dir}`), downscaled to 64x128 for the CPU.
_target_: gcrafter.data.datamodule.ShardDataModule
_convert_: all
root: ${paths.data_dir}
datasets:
  synthetic: 1.0
mode: auto                      # image iff num_frames == [1, 1]
num_frames: ${stage.frames}          # preset=quickstart: stage.quickstart's (conf/preset/quickstart.yaml)
batch_size: ${stage.batch_size}
num_workers: 1
frames_per_clip: 4              # image mode: frames drawn per decoded clip
resolution: [64, 128]           # fixed cover-resize of the stored 320x640 frames (K follows exactly)
random_resize: [1.0, 1.25]      # random zoom + centre crop (K follows exactly)
representation: decoupled       # decoupled | cuboid
robust_disparity: false
epoch_batches: ${stage.quickstart.val_every}
shuffle_buffer: 8
seed: ${seed}
split: train
val_split: val
val_clips: 2
val_frames: null                # default: num_frames[1]
val_batch_size: null            # default: batch_size
priors: auto                    # auto | require | ignore
build_synthetic:                # built on first use: data_prep.synthetic.ensure_synthetic_shards(root, ...)
  _target_: data_prep.synthetic.ensure_synthetic_shards
  _partial_: true
  sequences: 8
  frames: 24
  val_sequences: 2
  seed: 0
