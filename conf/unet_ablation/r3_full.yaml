# @package _global_
# Table 5 row 3 (the released configuration): latent alignment and the per-frame prior (MoGe in the full preset).
unet_ablation_name: r3_full
