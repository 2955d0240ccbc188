"""The frozen SVD parts of the training stages (SVD VAE, CLIP encoder): where each stage gets them, and the copy
of them that a stage exports.

Sources, first match wins: ``svd.dir`` (a local SVD-xt folder), else the ``svd/`` folder exported with the
predecessor stage (the very networks it was trained against), else the tiny random ones of the quickstart
(``svd.tiny_vae``, ``svd.tiny_image_encoder``, each from a fixed seed). With tiny parts a stage's export holds
``svd/`` (an SVD-layout folder: ``vae/``, and for the UNet stages ``image_encoder/ feature_extractor/
scheduler/``), so the next stage loads them instead of drawing them again.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path

import torch
from diffusers import AutoencoderKLTemporalDecoder

from gcrafter.models import load_svd_vae
from gcrafter.models.conditioning import ClipFrameEncoder
from gcrafter.models.edm import svd_scheduler
from gcrafter.models.tiny import TINY_CLIP
from gcrafter.runs import EXPORT_DIR

from .task_base import plain

__all__ = ["SVD_EXPORT_DIR", "build_clip", "build_svd_vae", "export_frozen", "exported_svd_dir"]

log = logging.getLogger(__name__)

SVD_EXPORT_DIR = "svd"
TINY_SEED = 0  # the quickstart's frozen tiny parts are drawn from this seed, whatever the global RNG


def exported_svd_dir(*sources: str | Path | None) -> Path | None:
    """The first ``svd/`` folder with a ``vae/config.json`` among ``sources`` (export or run directories)."""
    for source in sources:
        for path in ((Path(source) / SVD_EXPORT_DIR, Path(source) / EXPORT_DIR / SVD_EXPORT_DIR) if source else ()):
            if (path / "vae" / "config.json").is_file():
                return path
    return None


def _require(svd: Mapping, key: str) -> None:
    if svd.get("dir") is None and svd.get(key) is None:
        raise ValueError("svd.dir is required: pass svd.dir=/path/to/stable-video-diffusion-img2vid-xt (a local "
                         "folder with vae/, image_encoder/, feature_extractor/) or set GCRAFTER_SVD_DIR; "
                         f"preset=quickstart uses tiny random ones instead (svd.{key})")


def build_svd_vae(svd: Mapping, *exports: str | Path | None) -> AutoencoderKLTemporalDecoder:
    """Frozen SVD VAE: ``svd.dir``, else the one exported in ``exports``, else a tiny random one."""
    _require(svd, "tiny_vae")
    exported = exported_svd_dir(*exports) if svd.get("dir") is None else None
    if exported is not None:
        log.info("Using the tiny SVD VAE exported in %s", exported)
        vae = AutoencoderKLTemporalDecoder.from_pretrained(exported / "vae")
    else:
        vae = load_svd_vae(svd_dir=svd.get("dir"), tiny_config=None if svd.get("dir") else plain(svd["tiny_vae"]),
                           tiny_seed=TINY_SEED)
    vae.requires_grad_(False)
    return vae.eval()


def build_clip(svd: Mapping, *exports: str | Path | None) -> ClipFrameEncoder:
    """Frozen per-frame CLIP encoder: ``svd.dir``'s ``image_encoder/``, an exported tiny one, or a tiny random one."""
    _require(svd, "tiny_image_encoder")
    exported = exported_svd_dir(*exports) if svd.get("dir") is None else None
    if svd.get("dir") is not None:
        clip = ClipFrameEncoder.from_svd_dir(svd["dir"])
    elif exported is not None and (exported / "image_encoder" / "config.json").is_file():
        log.info("Using the tiny CLIP encoder exported in %s", exported)
        clip = ClipFrameEncoder.from_svd_dir(exported)
    else:
        clip = ClipFrameEncoder.tiny(plain(svd.get("tiny_image_encoder")) or TINY_CLIP, seed=TINY_SEED)
    clip.requires_grad_(False)
    return clip.eval()


def export_frozen(out_dir: str | Path, svd_vae: torch.nn.Module, clip: ClipFrameEncoder | None = None) -> Path:
    """Write the frozen tiny parts as an SVD-layout folder ``out_dir/svd/``: ``vae/`` and, with ``clip``,
    ``image_encoder/ feature_extractor/ scheduler/`` (what ``gcrafter-infer --svd-dir`` loads)."""
    path = Path(out_dir) / SVD_EXPORT_DIR
    svd_vae.save_pretrained(path / "vae")
    index = {"_class_name": "StableVideoDiffusionPipeline", "vae": ["diffusers", "AutoencoderKLTemporalDecoder"]}
    if clip is not None:
        clip.save_pretrained(path)
        svd_scheduler().save_pretrained(path / "scheduler")
        index.update({
            "feature_extractor": ["transformers", "CLIPImageProcessor"],
            "image_encoder": ["transformers", "CLIPVisionModelWithProjection"],
            "scheduler": ["diffusers", "EulerDiscreteScheduler"],
        })
    (path / "model_index.json").write_text(json.dumps(index, indent=2) + "\n")
    return path
