# Tiny randomly initialised SVD VAE (the diffusers SVD tests' dummy: downsampling x2, 4 latent channels).
dir: null
tiny_vae:
  block_out_channels: [32, 64]
  in_channels: 3
  out_channels: 3
  down_block_types: [DownEncoderBlock2D, DownEncoderBlock2D]
  latent_channels: 4
  layers_per_block: 1
