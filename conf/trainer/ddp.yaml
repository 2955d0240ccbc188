# Data-parallel on N devices of one node: trainer=ddp trainer.devices=8
# (CPU check: trainer=ddp trainer.accelerator=cpu trainer.devices=2). stage.batch_size is the global batch:
# per device = global / (devices x num_nodes x accumulation), the accumulation as batch.max_per_device needs.
defaults:
  - default
  - _self_
accelerator: gpu
devices: 8
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
  gradient_as_bucket_view: true
