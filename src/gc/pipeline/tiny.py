"""Tiny randomly initialised components in the released folder layouts (smoke runs and tests, no weights).

``write_tiny_components(root)`` writes, with ``save_pretrained``:

    root/model/point_map_vae/   PointMapVAE (2 levels, 32-64 channels, x2 downsampling)
    root/model/unet_determ/     UNetSpatioTemporalConditionModelVid2vid, 8 input channels
    root/model/unet_diff/       the same with 12 input channels
    root/svd/model_index.json   Stable Video Diffusion layout
    root/svd/vae/               AutoencoderKLTemporalDecoder (2 levels, 32-64 channels, x2 downsampling)
    root/svd/image_encoder/     CLIPVisionModelWithProjection (32-d embeddings)
    root/svd/feature_extractor/ CLIPImageProcessor
    root/svd/scheduler/         EulerDiscreteScheduler with SVD-xt's configuration

so ``GeometryCrafterPipeline.from_pretrained(root/"model", root/"svd")`` loads them exactly like the released
checkpoints. The models are :mod:`gcrafter.models.tiny`'s (the quickstart's). The outputs are meaningless; only
shapes, code paths and timings are real.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from diffusers import AutoencoderKLTemporalDecoder, EulerDiscreteScheduler

from gcrafter.models import PointMapVAE
from gcrafter.models.conditioning import ClipFrameEncoder
from gcrafter.models.edm import SVD_XT_SCHEDULER_CONFIG
from gcrafter.models.tiny import TINY_CLIP, TINY_PMAP_VAE, TINY_SVD_VAE, unet_config
from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid

__all__ = ["SVD_XT_SCHEDULER_CONFIG", "write_tiny_components"]

MODEL_INDEX = {
    "_class_name": "StableVideoDiffusionPipeline",
    "_diffusers_version": "0.24.0.dev0",
    "feature_extractor": ["transformers", "CLIPImageProcessor"],
    "image_encoder": ["transformers", "CLIPVisionModelWithProjection"],
    "scheduler": ["diffusers", "EulerDiscreteScheduler"],
    "unet": ["diffusers", "UNetSpatioTemporalConditionModel"],
    "vae": ["diffusers", "AutoencoderKLTemporalDecoder"],
}


def write_tiny_components(root: str | Path, seed: int = 0, variants: tuple[str, ...] = ("determ", "diff")) -> tuple[Path, Path]:
    """Write tiny random components under ``root``; returns ``(model_dir, svd_dir)``. Deterministic in ``seed``."""
    root = Path(root)
    model_dir, svd_dir = root / "model", root / "svd"
    gen_state = torch.random.get_rng_state()
    try:
        torch.manual_seed(seed)
        pmap = PointMapVAE(**TINY_PMAP_VAE)
        # the released zero-conv makes the residual encoder a no-op at init: give it small random weights so that
        # the prior's channels reach the latent in smoke runs and tests
        torch.nn.init.normal_(pmap.encoder.conv_out.weight, std=0.05)
        pmap.save_pretrained(model_dir / "point_map_vae")
        for variant in variants:
            in_ch = {"determ": 8, "diff": 12}[variant]
            unet = UNetSpatioTemporalConditionModelVid2vid(**unet_config(in_ch, TINY_CLIP["projection_dim"]))
            unet.save_pretrained(model_dir / f"unet_{variant}")
        AutoencoderKLTemporalDecoder(**TINY_SVD_VAE).save_pretrained(svd_dir / "vae")
        ClipFrameEncoder.tiny().save_pretrained(svd_dir)
        EulerDiscreteScheduler(**SVD_XT_SCHEDULER_CONFIG).save_pretrained(svd_dir / "scheduler")
        (svd_dir / "model_index.json").write_text(json.dumps(MODEL_INDEX, indent=2))
    finally:
        torch.random.set_rng_state(gen_state)
    return model_dir, svd_dir
