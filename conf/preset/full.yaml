# @package _global_
# Full-size models from local pretrained folders (svd.dir, ...) and the 14-dataset shard mix.
preset_name: full
