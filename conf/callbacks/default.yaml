checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.run_dir}/checkpoints
  filename: "step{step:07d}"
  auto_insert_metric_name: false
  save_last: true
  save_top_k: 2
  monitor: val/rel_p
  mode: min
  every_n_train_steps: ${trainer.val_check_interval}  # checkpoint after each validation
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
progress:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 1
preemption:
  _target_: gcrafter.tasks.fault_tolerance.PreemptionCheckpoint
  dirpath: ${paths.run_dir}/checkpoints
rng_state:
  _target_: gcrafter.tasks.fault_tolerance.RNGStateCheckpoint
monitor:
  _target_: gcrafter.tasks.monitoring.TrainingMonitor
  log_every_n_steps: ${trainer.log_every_n_steps}
visuals:  # TensorBoard RGB | GT disparity | predicted disparity | mask, and a point cloud (tasks with latest_visuals)
  _target_: gcrafter.tasks.visualize.PointMapVisualizer
  every_n_steps: ${trainer.val_check_interval}
# Validation on a benchmark subset (a proxy at training resolution; official numbers: gcrafter-infer +
# gcrafter-evaluate). Turn on: callbacks.benchmark_val.enabled=true paths.bench_dir=BENCH
# [callbacks.benchmark_val.names=[sintel,kitti]] [callbacks.benchmark_val.size=null: keep the clips' size].
benchmark_val:
  _target_: gcrafter.tasks.benchmark_validation.BenchmarkValidation
  enabled: false
  root: ${paths.bench_dir}      # BENCH holding NAME/filename_list.txt (python -m data_prep benchmark NAME ...)
  names: [sintel]
  clips: 2                      # first N clips per benchmark
  frames: 8                     # first T frames per clip
  size: [320, 640]              # [H, W], multiples of 64: the training resolution (cover-resize + centre crop, K exact)
  every_n_steps: ${trainer.val_check_interval}
