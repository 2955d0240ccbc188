# CPU, one process (preset=quickstart sets the run length: stage.quickstart.max_steps / val_every).
defaults:
  - default
  - _self_
accelerator: cpu
devices: 1
