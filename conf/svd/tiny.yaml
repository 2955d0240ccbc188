# Tiny randomly initialised SVD VAE (x2 downsampling, 4 latent channels) and CLIP vision tower (224 px input,
# 32-d embeddings): gcrafter.models.tiny's, each drawn from a fixed seed and exported with every stage (svd/),
# so the next stage loads the very networks its predecessor was trained against.
dir: null
tiny_vae:
  _target_: gcrafter.models.tiny.svd_vae_config
tiny_image_encoder:
  _target_: gcrafter.models.tiny.clip_config
