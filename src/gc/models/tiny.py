"""The tiny randomly initialised models: real architectures at toy width, meaningless weights.

One set, used by the quickstart configs (``conf/pmap_vae/tiny.yaml``, ``conf/svd/tiny.yaml``,
``conf/unet/tiny.yaml`` call these functions through Hydra's ``_target_``), the tests, the benchmarks and
``gcrafter-infer --tiny-random``. Both VAEs downsample x2 (4 latent channels) and the UNet x2, so processing
sizes must be multiples of 4; the CLIP tower takes 224 px input and gives 32-d embeddings. Each function returns
the constructor kwargs with ``overrides`` applied (an ablation row or a command-line key changes one value).
"""

from __future__ import annotations

__all__ = ["TINY_CLIP", "TINY_PMAP_VAE", "TINY_SVD_VAE", "clip_config", "pmap_vae_config", "svd_vae_config",
           "unet_config"]

# diffusers AutoencoderKLTemporalDecoder kwargs (the diffusers SVD pipeline tests' dummy VAE)
TINY_SVD_VAE = {
    "block_out_channels": [32, 64],
    "in_channels": 3,
    "out_channels": 3,
    "down_block_types": ["DownEncoderBlock2D", "DownEncoderBlock2D"],
    "latent_channels": 4,
    "layers_per_block": 1,
}
# gcrafter.models.PointMapVAE kwargs (1.23 M parameters). Decoder widths must be multiples of 64 (each head halves
# dec_block_out_channels[0] into a GroupNorm(32) block); dec_layers_per_block >= 2, since with 1 diffusers'
# mid-block attention is never used (unused parameters under DDP).
TINY_PMAP_VAE = {
    "in_channels": 4,
    "latent_channels": 4,
    "enc_down_block_types": ["DownEncoderBlock2D", "DownEncoderBlock2D"],
    "enc_block_out_channels": [32, 64],
    "enc_layers_per_block": 1,
    "dec_block_out_channels": [64, 64],
    "dec_layers_per_block": 2,
    "out_channels": [1, 1, 1],
    "mid_block_add_attention": True,
    "offset_scale_factor": 0.1,
}
# transformers CLIPVisionConfig kwargs (224 px input, 7x7 patches, 32-d embeddings)
TINY_CLIP = {
    "hidden_size": 32,
    "intermediate_size": 37,
    "projection_dim": 32,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "image_size": 224,
    "patch_size": 32,
}


def svd_vae_config(**overrides) -> dict:
    """Tiny SVD VAE kwargs (``AutoencoderKLTemporalDecoder``)."""
    return {**TINY_SVD_VAE, **overrides}


def pmap_vae_config(**overrides) -> dict:
    """Tiny point-map VAE kwargs (``PointMapVAE``) for a config group: the channel counts left to the task, which
    takes them from its representation (``representation_channels``), unless ``overrides`` give them."""
    return {**{k: v for k, v in TINY_PMAP_VAE.items() if k not in ("in_channels", "out_channels")}, **overrides}


def clip_config(**overrides) -> dict:
    """Tiny CLIP vision tower kwargs (``CLIPVisionConfig``)."""
    return {**TINY_CLIP, **overrides}


def unet_config(in_channels: int, cross_attention_dim: int = TINY_CLIP["projection_dim"], num_frames: int = 25,
                **overrides) -> dict:
    """Tiny SVD-layout UNet kwargs (as diffusers' SVD tests; ``UNetSpatioTemporalConditionModelVid2vid``)."""
    return {
        "in_channels": in_channels,
        "out_channels": 4,
        "block_out_channels": (32, 64),
        "down_block_types": ("CrossAttnDownBlockSpatioTemporal", "DownBlockSpatioTemporal"),
        "up_block_types": ("UpBlockSpatioTemporal", "CrossAttnUpBlockSpatioTemporal"),
        "layers_per_block": 1,
        "cross_attention_dim": cross_attention_dim,
        "num_attention_heads": (2, 4),
        "addition_time_embed_dim": 16,
        "projection_class_embeddings_input_dim": 3 * 16,
        "num_frames": num_frames,
        **overrides,
    }
