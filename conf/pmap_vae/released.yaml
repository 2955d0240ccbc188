# gcrafter.models.PointMapVAE kwargs: the released point_map_vae/config.json (98.24 M parameters). in_channels and
# out_channels follow model.representation (gcrafter.models.representation_channels: 4 and [1, 1, 1] as released).
latent_channels: 4
enc_down_block_types: [DownEncoderBlock2D, DownEncoderBlock2D, DownEncoderBlock2D, DownEncoderBlock2D]
enc_block_out_channels: [128, 256, 512, 512]
enc_layers_per_block: 2
dec_block_out_channels: [128, 256, 512, 512]
dec_layers_per_block: 2
mid_block_add_attention: true
offset_scale_factor: 0.1
