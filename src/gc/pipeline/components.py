"""Loading the inference components from the released layouts (or our ``save_pretrained`` exports).

``model_dir`` holds ``point_map_vae/`` and ``unet_determ/`` and/or ``unet_diff/``; ``svd_dir`` is a Stable Video
Diffusion base folder (``model_index.json``, ``vae/``, ``image_encoder/``, ``feature_extractor/``,
``scheduler/``). When ``svd_dir`` is not given it is looked for as ``model_dir`` itself, ``model_dir/svd`` or
``$GCRAFTER_SVD_DIR``. Nothing is downloaded.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from diffusers import EulerDiscreteScheduler

from gcrafter.models import PointMapVAE, load_svd_vae
from gcrafter.models.conditioning import ClipFrameEncoder
from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid, load_unet

__all__ = ["UNET_IN_CHANNELS", "Components", "find_svd_dir", "load_components"]

log = logging.getLogger(__name__)

UNET_IN_CHANNELS = {"determ": 8, "diff": 12}  # prior + video latents; noisy + video + prior latents
_SVD_PARTS = ("vae", "image_encoder", "feature_extractor", "scheduler")


@dataclass
class Components:
    """Everything the pipeline runs: the frozen SVD parts, the UNet and the point-map VAE."""

    vae: object
    clip: ClipFrameEncoder
    scheduler: EulerDiscreteScheduler
    unet: UNetSpatioTemporalConditionModelVid2vid
    point_map_vae: PointMapVAE
    variant: str


def _is_svd_dir(p: Path) -> bool:
    return all((p / part).is_dir() for part in _SVD_PARTS)


def find_svd_dir(model_dir: Path, svd_dir: str | Path | None) -> Path:
    """The SVD base folder: ``svd_dir`` if given, else ``model_dir``, ``model_dir/svd``, ``$GCRAFTER_SVD_DIR``."""
    if svd_dir is not None:
        p = Path(svd_dir)
        if not _is_svd_dir(p):
            missing = [part for part in _SVD_PARTS if not (p / part).is_dir()]
            raise FileNotFoundError(f"--svd-dir {p}: not a Stable Video Diffusion folder (missing {', '.join(missing)}/)")
        return p
    candidates = [model_dir, model_dir / "svd"]
    if os.environ.get("GCRAFTER_SVD_DIR"):
        candidates.append(Path(os.environ["GCRAFTER_SVD_DIR"]))
    for p in candidates:
        if _is_svd_dir(p):
            return p
    raise FileNotFoundError(
        f"no Stable Video Diffusion folder: pass --svd-dir (svd_dir=) pointing to a local copy of "
        f"stabilityai/stable-video-diffusion-img2vid-xt with {', '.join(_SVD_PARTS)}/ (looked in "
        f"{', '.join(str(c) for c in candidates)})"
    )


def load_components(model_dir: str | Path, svd_dir: str | Path | None = None, variant: str = "determ") -> Components:
    """Load the released (or our exported) folders on the CPU in float32."""
    if variant not in UNET_IN_CHANNELS:
        raise ValueError(f"variant must be 'determ' or 'diff' (--variant), got {variant!r}")
    model_dir = Path(model_dir)
    pm_dir, unet_dir = model_dir / "point_map_vae", model_dir / f"unet_{variant}"
    for d, what in ((pm_dir, "the point-map VAE"), (unet_dir, f"the {variant} UNet")):
        if not (d / "config.json").is_file():
            raise FileNotFoundError(f"--model-dir {model_dir}: expected {d.name}/config.json ({what})")
    svd = find_svd_dir(model_dir, svd_dir)
    log.info("Loading %s, %s and the SVD parts of %s", pm_dir, unet_dir, svd)
    point_map_vae = PointMapVAE.from_pretrained(pm_dir).float().eval()
    unet = load_unet(unet_dir).float().eval()
    expected = UNET_IN_CHANNELS[variant]
    if unet.config.in_channels != expected:
        raise ValueError(f"{unet_dir}/config.json: in_channels={unet.config.in_channels}, the {variant} variant "
                         f"needs {expected}")
    vae = load_svd_vae(svd).eval()
    clip = ClipFrameEncoder.from_svd_dir(svd).eval()
    scheduler = EulerDiscreteScheduler.from_pretrained(svd / "scheduler")
    for m in (point_map_vae, unet, vae, clip):
        m.requires_grad_(False)
    return Components(vae, clip, scheduler, unet, point_map_vae, variant)
