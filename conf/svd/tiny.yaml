# Tiny randomly initialised SVD VAE (the diffusers SVD tests' dummy: downsampling x2, 4 latent channels).
dir: null
tiny_vae:
  block_out_channels: [32, 64]
  in_channels: 3
  out_channels: 3
  down_block_types: [DownEncoderBlock2D, DownEncoderBlock2D]
  latent_channels: 4
  layers_per_block: 1
# Tiny random CLIP vision tower (per-frame image embeddings of the UNet stages); 224 px input, 32-d embeddings.
tiny_image_encoder:
  hidden_size: 32
  intermediate_size: 37
  projection_dim: 32
  num_hidden_layers: 2
  num_attention_heads: 4
  image_size: 224
  patch_size: 32
