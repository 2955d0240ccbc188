# @package _global_
# Table 3 "w/o point map VAE" (DepthCrafter-style): the UNet diffuses the frozen SVD VAE's latent of the
# normalised disparity (repeated to 3 channels; the prior's disparity likewise) and the SVD decoder turns it back
# into disparity; everything else as r3_full. Scored with Rel^d and delta^d (val/rel_d, val/delta_d, the affine
# disparity protocol); the "w/" row of Table 3 is r3_full. Needs no point-map VAE: standalone,
#   python train.py +experiment=unet_stage1 +unet_ablation=r4_no_pmap_vae init_from=null [preset=quickstart]
unet_ablation_name: r4_no_pmap_vae
model:
  latent_space: disparity
callbacks:
  checkpoint:
    monitor: val/rel_d            # no point map to score: checkpoints are ranked by Rel^d
