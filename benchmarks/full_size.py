"""Released architectures with random weights, built directly on the target device (no download, no weights).

SVD-xt UNet (diffusers' ``UNetSpatioTemporalConditionModel`` defaults are SVD-xt's, 1.52 B parameters), the
SVD-xt VAE, the CLIP ViT-H/14 vision tower of SVD-xt's ``image_encoder/`` and the released point-map VAE
(``conf/pmap_vae/released.yaml``, 98.2 M parameters). Construction under ``torch.device(device)`` initialises the
weights on the device (seconds on a GPU instead of a minute of CPU initialisation); ``.to(device)`` then moves
the few blend factors diffusers makes with the legacy ``torch.Tensor`` constructor, which ignores the device
context. ``device="meta"`` builds them without memory, for ``inference_cost.py``.
"""

from __future__ import annotations

import torch
from diffusers import AutoencoderKLTemporalDecoder, EulerDiscreteScheduler

from gcrafter.models import PointMapVAE
from gcrafter.models.conditioning import ClipFrameEncoder
from gcrafter.models.edm import SVD_XT_SCHEDULER_CONFIG
from gcrafter.models.svd_vae import SVD_XT_VAE_CONFIG
from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid
from gcrafter.pipeline.components import UNET_IN_CHANNELS, Components

__all__ = ["CLIP_VIT_H_CONFIG", "RELEASED_PMAP_VAE_CONFIG", "full_components", "full_unet"]

# stabilityai/stable-video-diffusion-img2vid-xt image_encoder/config.json (architecture only)
CLIP_VIT_H_CONFIG = {
    "hidden_size": 1280, "intermediate_size": 5120, "projection_dim": 1024, "num_hidden_layers": 32,
    "num_attention_heads": 16, "image_size": 224, "patch_size": 14, "hidden_act": "gelu",
}
# TencentARC/GeometryCrafter point_map_vae/config.json
RELEASED_PMAP_VAE_CONFIG = {
    "in_channels": 4, "latent_channels": 4, "enc_down_block_types": ["DownEncoderBlock2D"] * 4,
    "enc_block_out_channels": [128, 256, 512, 512], "enc_layers_per_block": 2,
    "dec_block_out_channels": [128, 256, 512, 512], "dec_layers_per_block": 2, "out_channels": [1, 1, 1],
    "mid_block_add_attention": True, "offset_scale_factor": 0.1,
}


def full_unet(variant: str, device: str | torch.device = "cpu", seed: int = 0) -> UNetSpatioTemporalConditionModelVid2vid:
    """The SVD-xt UNet with the variant's input channels (12 diff, 8 determ), random weights, float32."""
    torch.manual_seed(seed)
    with torch.device(device):
        unet = UNetSpatioTemporalConditionModelVid2vid(in_channels=UNET_IN_CHANNELS[variant])
    return unet.to(device).eval().requires_grad_(False)


def full_components(variant: str, device: str | torch.device = "cpu", shared: Components | None = None) -> Components:
    """All inference components of ``variant``; ``shared`` reuses its SVD VAE, CLIP and point-map VAE."""
    if shared is None:
        torch.manual_seed(0)
        with torch.device(device):
            vae = AutoencoderKLTemporalDecoder(**SVD_XT_VAE_CONFIG).eval().requires_grad_(False)
            clip = ClipFrameEncoder.tiny(CLIP_VIT_H_CONFIG).eval().requires_grad_(False)
            pmap = PointMapVAE(**RELEASED_PMAP_VAE_CONFIG).eval().requires_grad_(False)
        vae, pmap = vae.to(device), pmap.to(device)
    else:
        vae, clip, pmap = shared.vae, shared.clip, shared.point_map_vae
    return Components(vae, clip, EulerDiscreteScheduler(**SVD_XT_SCHEDULER_CONFIG), full_unet(variant, device), pmap,
                      variant)
