# CPU, tiny models, a few minutes on 2 cores.
defaults:
  - default
  - _self_
accelerator: cpu
devices: 1
max_steps: ${stage.quickstart.max_steps}
val_check_interval: ${stage.quickstart.val_every}
limit_val_batches: 2
log_every_n_steps: 5
