# Data-parallel on N devices: trainer=ddp trainer.devices=8 (or trainer.accelerator=cpu trainer.devices=2).
defaults:
  - default
  - _self_
devices: 2
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  find_unused_parameters: false
