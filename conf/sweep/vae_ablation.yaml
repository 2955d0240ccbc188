# @package _global_
# The five rows of the paper's VAE ablation (Table 4), one run each, stage 1:
#   python train.py -m +experiment=vae_stage1 +sweep=vae_ablation [preset=quickstart]
# Runs land in <multirun dir>/<row name>/. The rows with temporal layers (r4_full, r5_no_alignment) then
# get their video stage from that directory:
#   python train.py -m +experiment=vae_stage2 +sweep=vae_ablation_stage2 sweep_from=<multirun dir>
# Summary table: python -m gcrafter.cli.sweep_summary <multirun dir> [<stage-2 multirun dir>]
hydra:
  sweeper:
    params:
      +vae_ablation: r1_cuboid,r2_decoupled,r3_no_ms,r4_full,r5_no_alignment
  sweep:
    subdir: ${vae_ablation_name}
