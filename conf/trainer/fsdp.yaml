# Fully sharded data parallel for the UNet stages: each spatio-temporal UNet block is one FSDP unit.
defaults:
  - ddp
  - _self_
strategy:
  _target_: gcrafter.tasks.scale.fsdp_strategy
  wrap_modules:
    - diffusers.models.unets.unet_3d_blocks.CrossAttnDownBlockSpatioTemporal
    - diffusers.models.unets.unet_3d_blocks.DownBlockSpatioTemporal
    - diffusers.models.unets.unet_3d_blocks.CrossAttnUpBlockSpatioTemporal
    - diffusers.models.unets.unet_3d_blocks.UpBlockSpatioTemporal
    - diffusers.models.unets.unet_3d_blocks.UNetMidBlockSpatioTemporal
  sharding_strategy: FULL_SHARD
  activation_checkpointing: false
