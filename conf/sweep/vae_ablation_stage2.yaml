# @package _global_
# Stage 2 (temporal layers on video) for the Table 4 rows that have temporal layers, each initialised from
# the same row of a finished stage-1 ablation sweep:
#   python train.py -m +experiment=vae_stage2 +sweep=vae_ablation_stage2 sweep_from=<stage-1 multirun dir>
hydra:
  sweeper:
    params:
      +vae_ablation: r4_full,r5_no_alignment
  sweep:
    subdir: ${vae_ablation_name}
sweep_from: ???
init_from: ${sweep_from}/${vae_ablation_name}
