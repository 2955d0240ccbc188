# Ablation without prior (Table 5 row 2): no prior latent; the diff UNet has 8 input channels.
_target_: gcrafter.models.priors.get_prior
name: none
