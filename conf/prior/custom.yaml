# Any other image model as the per-frame prior (the paper swaps in DUSt3R): prior._target_=your.module.YourPrior
# (a gcrafter.models.priors.GeometryPrior subclass, or any callable frames [T,3,H,W] in [0,1] ->
# (points [T,H,W,3], mask [T,H,W])); constructor kwargs with +prior.KEY=VALUE.
_target_: ???
