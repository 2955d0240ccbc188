# Tiny PointMapVAE (1.23 M parameters) matching svd/tiny's downsampling (x2). Decoder widths must be
# multiples of 64 (each head halves dec_block_out_channels[0] into a GroupNorm(32) block).
in_channels: 4
latent_channels: 4
enc_down_block_types: [DownEncoderBlock2D, DownEncoderBlock2D]
enc_block_out_channels: [32, 64]
enc_layers_per_block: 1
dec_block_out_channels: [64, 64]
dec_layers_per_block: 2         # >= 2: with 1, diffusers' mid-block attention is never used (DDP unused params)
out_channels: [1, 1, 1]
mid_block_add_attention: true
offset_scale_factor: 0.1
