# Run directories never collide: microsecond timestamps (single runs) and job numbers (sweeps).
run:
  dir: ${paths.output_root}/${stage.name}/${now:%Y-%m-%d_%H-%M-%S_%f}
sweep:
  dir: ${paths.output_root}/multirun/${stage.name}/${now:%Y-%m-%d_%H-%M-%S_%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
