# Single device (GPU when available). stage.batch_size is the global batch: train.py splits it over
# devices x nodes and gradient accumulation (gcrafter.batch_plan; the start-of-run line shows the split).
_target_: lightning.pytorch.Trainer
accelerator: auto
devices: 1
num_nodes: 1
strategy: auto
precision: null          # null: the stage's default (stage.precision on GPUs, 32-true on the CPU; gcrafter.precision)
max_steps: ${stage.max_steps}
val_check_interval: ${stage.val_every}
check_val_every_n_epoch: null
limit_val_batches: 16      # per rank; the set is dealt out to the ranks and the datasets take turns (docs/scale.md)
log_every_n_steps: 10
accumulate_grad_batches: null  # null: derived from the global batch, the devices and batch.max_per_device
gradient_clip_val: 1.0
num_sanity_val_steps: -1     # a full validation before training: val/rel_p_first is the starting point
enable_model_summary: true
default_root_dir: ${paths.run_dir}
