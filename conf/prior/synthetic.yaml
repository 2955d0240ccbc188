# SIMULATED prior: ground truth degraded like an image model's output (per-frame scale and focal jitter,
# blur, flicker, holes). For the quickstart and tests; it is not a real model.
_target_: gcrafter.models.priors.get_prior
name: synthetic
scale_jitter: 0.1
focal_jitter: 0.08
blur_sigma: 1.0
flicker: 0.05
holes: 1.0
hole_size: 0.08
