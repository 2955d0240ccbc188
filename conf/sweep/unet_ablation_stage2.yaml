# @package _global_
# UNet stage 2 (temporal layers, long clips) of each Table 5 row, initialised from the same row of a finished
# stage-1 sweep (its export holds the UNet and the point-map VAE it was trained with):
#   python train.py -m +experiment=unet_stage2 +sweep=unet_ablation_stage2 sweep_from=<stage-1 multirun dir>
hydra:
  sweeper:
    params:
      +unet_ablation: r1_no_alignment,r2_no_prior,r3_full,r4_no_pmap_vae
  sweep:
    subdir: ${unet_ablation_name}
sweep_from: ???
vae_no_alignment: null  # the VAE comes with init_from's export
init_from: ${sweep_from}/${unet_ablation_name}
