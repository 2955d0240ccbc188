# Data-parallel on N devices of one node: trainer=ddp trainer.devices=8
# (CPU check: trainer=ddp trainer.accelerator=cpu trainer.devices=2). Per-device batch = stage.batch_size;
# global batch = devices x num_nodes x stage.batch_size x accumulate_grad_batches (logged at start).
defaults:
  - default
  - _self_
accelerator: gpu
devices: 8
precision: bf16-mixed
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
  gradient_as_bucket_view: true
