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
lr_monitor:                     # train/lr (the scheduler's name in TrainTask.configure_optimizers)
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
throughput:                     # train/device/samples_per_sec (clips), train/device/items_per_sec (frames)
  _target_: lightning.pytorch.callbacks.ThroughputMonitor
  batch_size_fn:
    _target_: gcrafter.tasks.monitoring.clips_in_batch
    _partial_: true
  length_fn:
    _target_: gcrafter.tasks.monitoring.frames_in_batch
    _partial_: true
  window_size: 20
device_stats:                   # CUDA memory statistics on GPUs (nothing on the CPU: cpu_stats false)
  _target_: lightning.pytorch.callbacks.DeviceStatsMonitor
  cpu_stats: false
progress:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 1
preemption:
  _target_: gcrafter.tasks.fault_tolerance.PreemptionCheckpoint
  dirpath: ${paths.run_dir}/checkpoints
rng_state:
  _target_: gcrafter.tasks.fault_tolerance.RNGStateCheckpoint
batch_plan:                     # "batch: P per device x D devices x A accumulation = G global" at start
  _target_: gcrafter.tasks.monitoring.BatchPlanLine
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
