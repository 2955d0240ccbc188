# @package _global_
# Table 5 row 5 ("Ours(G) + DUSt3R"): the full model with another image model as the per-frame prior, through
# the same interface (conf/prior/custom.yaml). Not in the default sweep (it needs your model):
#   +unet_ablation=r5_other_prior prior._target_=your.module.YourPrior [+prior.KEY=VALUE ...]
defaults:
  - override /prior: custom
unet_ablation_name: r5_other_prior
