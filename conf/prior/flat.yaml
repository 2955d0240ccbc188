# No weights: a fronto-parallel plane at unit depth with a 60-degree horizontal FoV (smoke runs).
_target_: gcrafter.models.priors.get_prior
name: flat
fov_x_deg: 60.0
