# Single device (GPU when available). Per-device batch: stage.batch_size; global batch is logged.
_target_: lightning.pytorch.Trainer
accelerator: auto
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true
max_steps: ${stage.max_steps}
val_check_interval: ${stage.val_every}
check_val_every_n_epoch: null
limit_val_batches: 8
log_every_n_steps: 10
accumulate_grad_batches: 1
gradient_clip_val: 1.0
num_sanity_val_steps: 0
enable_model_summary: true
default_root_dir: ${paths.run_dir}
