# @package _global_
# Full-size models from local pretrained folders (svd.dir, ...) and the 14-dataset shard mix.
preset_name: full
batch:  # the per-device cap of the global batch (train.py derives the accumulation)
  max_per_device: ${stage.max_per_device}
