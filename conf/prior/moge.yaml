# MoGe v1 (the released prior): a local install (`pip install git+https://github.com/microsoft/MoGe.git`) and
# a local checkpoint: prior.checkpoint=/path/to/moge-vitl/model.pt or GCRAFTER_MOGE_CHECKPOINT. Loaded on first use,
# so runs whose shards carry stored priors (python -m data_prep prior ...) never need it.
_target_: gcrafter.models.priors.get_prior
name: moge
checkpoint: ${oc.env:GCRAFTER_MOGE_CHECKPOINT,null}
resolution_level: 9
chunk_size: 8
