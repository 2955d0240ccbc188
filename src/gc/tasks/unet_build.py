"""Networks of the UNet stages, built from plain config nodes and predecessor exports.

Sources (``init_from`` is what train.py resolves: a VAE stage-2 export for UNet stage 1, a UNet stage-1 export
for UNet stage 2):

- frozen SVD VAE and CLIP encoder: :mod:`gcrafter.tasks.frozen_parts` (``svd.dir``, else the ``svd/`` folder
  exported beside the point-map VAE or with ``init_from``, else the quickstart's tiny random ones);
- point-map VAE: ``vae_from`` (the latent-alignment ablation: any VAE run/export) or ``init_from/point_map_vae``;
- UNet: stage 1 from ``unet.pretrained`` (a DepthCrafter ``unet/`` folder, widened to the prior channels) or a
  tiny random one (``unet.tiny``); stage 2 from ``init_from/unet_<variant>``.

Exports hold ``point_map_vae/`` + ``unet_diff/`` or ``unet_determ/`` (the released model-dir layout) and, for tiny
SVD components, ``svd/`` with ``vae/ image_encoder/ feature_extractor/ scheduler/`` (an SVD-layout folder).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path

from gcrafter.models import PointMapVAE
from gcrafter.models.tiny import unet_config
from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid, load_unet, unet_in_channels
from gcrafter.runs import EXPORT_DIR

from .task_base import plain

__all__ = ["PMAP_VAE_DIR", "UNET_DIRS", "build_unet", "load_point_map_vae", "resolve_vae_dir"]

log = logging.getLogger(__name__)

PMAP_VAE_DIR = "point_map_vae"
UNET_DIRS = {"diff": "unet_diff", "determ": "unet_determ"}


def resolve_vae_dir(vae_from: str | None, init_from: str | None) -> Path:
    """The ``point_map_vae/`` folder of ``vae_from`` (run dir, export dir or the folder itself) or of ``init_from``."""
    source, key = (vae_from, "model.vae_from") if vae_from else (init_from, "init_from")
    if not source:
        raise ValueError("UNet stages need a trained point-map VAE: init_from=auto finds the newest VAE stage-2 run "
                         "(run `python train.py +experiment=vae_stage2` first), or pass init_from=RUN_DIR|EXPORT_DIR "
                         "or model.vae_from=DIR")
    path = Path(source)
    for cand in (path / EXPORT_DIR / PMAP_VAE_DIR, path / PMAP_VAE_DIR):
        if (cand / "config.json").is_file():
            return cand
    if (path / "config.json").is_file() and "offset_scale_factor" in json.loads((path / "config.json").read_text()):
        return path  # the point_map_vae/ folder itself
    raise FileNotFoundError(f"{key}={source}: no point_map_vae/config.json in it (expected a VAE run directory, "
                            "an export directory or a point_map_vae/ folder)")


def load_point_map_vae(vae_from: str | None, init_from: str | None) -> tuple[PointMapVAE, Path]:
    """Frozen point-map VAE (decoupled representation) and the folder it came from."""
    path = resolve_vae_dir(vae_from, init_from)
    vae = PointMapVAE.from_pretrained(path)
    if vae.representation != "decoupled":
        raise ValueError(f"{path}: a {vae.representation!r} point-map VAE; the UNet stages use the released decoupled "
                         "representation (the prior latent is encoded as [imap, log z, disparity, mask])")
    vae.requires_grad_(False)
    log.info("Loaded point-map VAE from %s", path)
    return vae.eval(), path


def build_unet(
    stage: int,
    unet: Mapping,
    variant: str,
    use_prior: bool,
    init_from: str | None,
    cross_attention_dim: int,
) -> UNetSpatioTemporalConditionModelVid2vid:
    """Stage 1: ``unet.pretrained`` (widened) or ``unet.tiny``; stage 2: ``init_from/unet_<variant>`` (exact channels)."""
    in_channels = unet_in_channels(variant, use_prior)
    if stage == 2:
        path = Path(init_from) / UNET_DIRS[variant] if init_from else None
        if path is None or not (path / "config.json").is_file():
            raise FileNotFoundError(f"UNet stage 2 needs init_from with {UNET_DIRS[variant]}/ (a unet_stage1 export of "
                                    f"the {variant} variant), got init_from={init_from}")
        model = load_unet(path)
        if model.config.in_channels != in_channels:
            raise ValueError(f"{path}: {model.config.in_channels} input channels, but variant={variant} with "
                             f"prior={'on' if use_prior else 'none'} needs {in_channels}: use the same prior setting "
                             "as stage 1")
    elif unet.get("pretrained"):
        model = load_unet(unet["pretrained"], in_channels=in_channels)
    elif unet.get("tiny") is not None:
        cfg = unet_config(in_channels, cross_attention_dim, **plain(unet["tiny"]))
        cfg["in_channels"], cfg["cross_attention_dim"] = in_channels, cross_attention_dim
        model = UNetSpatioTemporalConditionModelVid2vid(**cfg)
    else:
        raise ValueError("unet.pretrained is required: a local DepthCrafter UNet folder (tencent/DepthCrafter unet/, "
                         "8 input channels), or unet=tiny for a random tiny UNet")
    if model.config.cross_attention_dim != cross_attention_dim:
        raise ValueError(f"UNet cross_attention_dim={model.config.cross_attention_dim} does not match the CLIP "
                         f"embedding size {cross_attention_dim} (svd.dir and unet.pretrained must belong together)")
    return model
