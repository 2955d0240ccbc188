"""Test helpers of the UNet stages: tiny configs, a point-map VAE export, batches in the batch contract."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import pytest
import torch
from diffusers import UNetSpatioTemporalConditionModel

from gcrafter.models import PointMapVAE
from gcrafter.models.tiny import TINY_CLIP, TINY_PMAP_VAE, unet_config
from tests.vae_fixtures import TINY_SVD as VAE_TINY_SVD

TINY_SVD = {**VAE_TINY_SVD, "tiny_image_encoder": dict(TINY_CLIP)}  # svd node of preset=quickstart (UNet stages)
TINY_UNET = {"pretrained": None, "tiny": {}}  # unet node of preset=quickstart


def adamw():
    return functools.partial(torch.optim.AdamW, lr=1e-3)


def write_vae_export(root: Path, seed: int = 0) -> Path:
    """A VAE-stage export directory ``root`` with a tiny random ``point_map_vae/`` (encoder offset non-zero)."""
    torch.manual_seed(seed)
    vae = PointMapVAE(**TINY_PMAP_VAE)
    with torch.no_grad():
        vae.encoder.conv_out.weight.normal_(0, 0.02)  # a trained encoder's offset is not zero
    vae.save_pretrained(Path(root) / "point_map_vae")
    return Path(root)


def write_released_unet(path: Path, in_channels: int, class_name: str = "UNetSpatioTemporalConditionModelVid2vid",
                        seed: int = 0) -> UNetSpatioTemporalConditionModel:
    """A tiny diffusers SVD UNet saved with ``save_pretrained`` and its config's ``_class_name`` replaced."""
    torch.manual_seed(seed)
    ref = UNetSpatioTemporalConditionModel(**unet_config(in_channels)).eval()
    ref.save_pretrained(path)
    cfg_path = Path(path) / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["_class_name"] = class_name
    cfg_path.write_text(json.dumps(cfg))
    return ref


def tiny_batch(B: int = 1, T: int = 2, H: int = 16, W: int = 32, seed: int = 0, prior: bool = False) -> dict:
    """A compact batch (batch contract): a tilted ground plane with a box, sky (invalid) on top.

    With ``prior``: stored-prior keys too (a jittered copy of the ground truth, released nf convention).
    """
    g = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    out = {k: [] for k in ("rgb", "depth", "mask", "K")}
    for _ in range(B):
        f = W / (2 * math.tan(math.radians(float(torch.empty(1).uniform_(45, 75, generator=g)) / 2)))
        ds, ms, rgbs = [], [], []
        for t in range(T):
            ground = 1.0 + 3.0 * (1.0 - v / H) + 0.1 * torch.sin((u + t) / 3)
            box = ((u - W / 2 - t).abs() < W / 6) & ((v - H / 2).abs() < H / 5)
            d = torch.where(box, torch.full_like(ground, 0.8), ground)
            m = v >= H // 4
            ds.append(torch.where(m, d, torch.zeros_like(d)))
            ms.append(m)
            rgbs.append((torch.stack([d, 1 / d, box.float()]) * 60).clamp(0, 255).to(torch.uint8))
        d, m = torch.stack(ds), torch.stack(ms)
        out["depth"].append((d / d[m].mean()).float())
        out["mask"].append(m)
        out["rgb"].append(torch.stack(rgbs))
        out["K"].append(torch.tensor([[f, f, (W - 1) / 2, (H - 1) / 2]] * T))
    batch = {k: torch.stack(v) for k, v in out.items()}
    batch["K"] = batch["K"].float()
    batch["key"] = [f"test/seq{b}/000000" for b in range(B)]
    if prior:
        batch["prior_depth"] = batch["depth"].float() * 1.1
        batch["prior_mask"] = batch["mask"].clone()
        nfx = (W - 1) / (2 * batch["K"][..., 0] * 1.05)
        nfy = (H - 1) / (2 * batch["K"][..., 1] * 1.05)
        batch["prior_nf"] = torch.stack([nfx, nfy], dim=-1)  # [B, T, 2]
    return batch


@pytest.fixture(autouse=False)
def one_thread():
    """Run a test single-threaded (tiny models: thread start-up and contention cost more than they save)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
