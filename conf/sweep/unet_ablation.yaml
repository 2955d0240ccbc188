# @package _global_
# The training rows of the paper's UNet ablations (Table 5, and Table 3 as r4_no_pmap_vae), UNet stage 1, one run each:
#   python train.py -m +experiment=unet_stage1 +sweep=unet_ablation vae_no_alignment=<VAE run without L_identity>
#     [preset=quickstart]
# Runs land in <multirun dir>/<row name>/; stage 2 of each row:
#   python train.py -m +experiment=unet_stage2 +sweep=unet_ablation_stage2 sweep_from=<stage-1 multirun dir>
# Row 5 (another image model as prior): +unet_ablation=r5_other_prior prior._target_=your.module.YourPrior
# Summary table: python -m gcrafter.cli.sweep_summary <multirun dir> [<stage-2 multirun dir>]
hydra:
  sweeper:
    params:
      +unet_ablation: r1_no_alignment,r2_no_prior,r3_full,r4_no_pmap_vae
  sweep:
    subdir: ${unet_ablation_name}
vae_no_alignment: ???   # run/export dir of a point-map VAE trained with model.latent_alignment=false
