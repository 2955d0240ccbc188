"""Test helpers of the point-map VAE: tiny configs, hand-made batches in the batch contract, Hydra helpers."""

from __future__ import annotations

import math

import torch

from gcrafter.data.targets import make_targets
from gcrafter.models.tiny import TINY_PMAP_VAE, TINY_SVD_VAE  # noqa: F401  (TINY_PMAP_VAE re-exported for the tests)

TINY_SVD = {"dir": None, "tiny_vae": dict(TINY_SVD_VAE)}  # the svd config node of preset=quickstart (VAE stages)


def compact_batch(B: int = 2, T: int = 1, H: int = 32, W: int = 64, seed: int = 0) -> dict:
    """A compact batch (rgb, depth, mask, K, key): a tilted plane with a box in front, sky on top."""
    g = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    depth, mask, rgb, K = [], [], [], []
    for _ in range(B):
        f = W / (2 * math.tan(math.radians(float(torch.empty(1).uniform_(40, 80, generator=g)) / 2)))
        clip_d, clip_m, clip_rgb = [], [], []
        for t in range(T):
            shift = t * 0.5
            ground = 1.0 + 3.0 * (1.0 - v / H) + 0.1 * torch.sin((u + shift) / 5)  # [H, W]
            box = ((u - W / 2 - shift).abs() < W / 6) & ((v - H / 2).abs() < H / 5)
            d = torch.where(box, torch.full_like(ground, 0.8), ground)
            m = v > H * 0.2  # sky above
            clip_d.append(torch.where(m, d, torch.zeros_like(d)))
            clip_m.append(m)
            clip_rgb.append((torch.stack([d, 1 / d, box.float()]) * 60).clamp(0, 255).to(torch.uint8))
        d = torch.stack(clip_d)
        m = torch.stack(clip_m)
        scale = d[m].mean()
        depth.append((d / scale).float())  # float32, the batch contract
        mask.append(m)
        rgb.append(torch.stack(clip_rgb))
        K.append(torch.tensor([[f, f, (W - 1) / 2, (H - 1) / 2]] * T))
    return {
        "rgb": torch.stack(rgb),  # [B, T, 3, H, W]
        "depth": torch.stack(depth),  # [B, T, H, W]
        "mask": torch.stack(mask),  # [B, T, H, W]
        "K": torch.stack(K).float(),  # [B, T, 4]
        "key": [f"test/seq{b}/000000" for b in range(B)],
    }


def full_batch(representation: str = "decoupled", **kwargs) -> dict:
    """``make_targets`` of a ``compact_batch``: the targets dict (video, points, mask, pmap, disp, vae_input)."""
    return make_targets(compact_batch(**kwargs), representation=representation)


def train_batch(representation: str = "decoupled", **kwargs) -> dict:
    """What training_step receives: the compact batch plus ``batch["targets"]`` (as ShardDataModule adds it)."""
    batch = compact_batch(**kwargs)
    return {**batch, "targets": make_targets(batch, representation=representation)}


# -- the released state-dict layout, written out from the reference description (independent of our code) --

RELEASED_CONFIG_KEYS = {
    "in_channels", "latent_channels", "enc_down_block_types", "enc_block_out_channels", "enc_layers_per_block",
    "dec_block_out_channels", "dec_layers_per_block", "out_channels", "mid_block_add_attention", "offset_scale_factor",
}


def _wb(prefix: str, *names: str) -> list[str]:
    return [f"{prefix}.{n}.{p}" for n in names for p in ("weight", "bias")]


def _resnet2d(prefix: str, shortcut: bool) -> list[str]:
    return _wb(prefix, "norm1", "conv1", "norm2", "conv2") + (_wb(prefix, "conv_shortcut") if shortcut else [])


def _st_resblock(prefix: str, shortcut: bool) -> list[str]:
    return (
        _resnet2d(f"{prefix}.spatial_res_block", shortcut)
        + _wb(f"{prefix}.temporal_res_block", "norm1", "conv1", "norm2", "conv2")
        + [f"{prefix}.time_mixer.mix_factor"]
    )


def _attention(prefix: str) -> list[str]:
    return _wb(prefix, "group_norm", "to_q", "to_k", "to_v", "to_out.0")


def released_state_dict_keys(cfg: dict) -> set[str]:
    """Expected state-dict keys of a point-map VAE config, from official_release.md section 2."""
    keys = _wb("encoder", "conv_in", "conv_norm_out", "conv_out")
    enc = list(cfg["enc_block_out_channels"])
    prev = enc[0]
    for i, ch in enumerate(enc):
        for j in range(cfg["enc_layers_per_block"]):
            keys += _resnet2d(f"encoder.down_blocks.{i}.resnets.{j}", shortcut=(j == 0 and prev != ch))
        if i < len(enc) - 1:
            keys += _wb(f"encoder.down_blocks.{i}.downsamplers.0", "conv")
        prev = ch
    keys += _attention("encoder.mid_block.attentions.0")
    keys += _resnet2d("encoder.mid_block.resnets.0", False) + _resnet2d("encoder.mid_block.resnets.1", False)
    dec = list(cfg["dec_block_out_channels"])
    keys += _wb("decoder", "conv_in")
    keys += _attention("decoder.mid_block.attentions.0")
    for j in range(cfg["dec_layers_per_block"]):
        keys += _st_resblock(f"decoder.mid_block.resnets.{j}", False)
    rev = dec[::-1]
    prev = rev[0]
    for i, ch in enumerate(rev):
        for j in range(cfg["dec_layers_per_block"] + 1):
            keys += _st_resblock(f"decoder.up_blocks.{i}.resnets.{j}", shortcut=(j == 0 and prev != ch))
        if i < len(rev) - 1:
            keys += _wb(f"decoder.up_blocks.{i}.upsamplers.0", "conv")
        prev = ch
    for k in range(len(cfg.get("out_channels", (1, 1, 1)))):
        keys += _wb(f"decoder.out_blocks.{k}", "0", "2", "5")
        keys += _st_resblock(f"decoder.out_blocks.{k}.3", False)
        keys += _wb(f"decoder.time_conv_outs.{k}", "")
    return {k.replace("..", ".") for k in keys}


# -- Hydra composition -------------------------------------------------------------------------------------

CONF_DIR = __import__("pathlib").Path(__file__).resolve().parents[1] / "conf"
ABLATION_ROWS = ("r1_cuboid", "r2_decoupled", "r3_no_ms", "r4_full", "r5_no_alignment")


def compose_vae(overrides: list[str], hydra_node: bool = True):
    """``compose("train", overrides)`` on the repository's conf/ (with the hydra node unless told not to)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=overrides, return_hydra_config=hydra_node)


def build_tiny_shards(root) -> str:
    """Synthetic schema-v1 shards at 32x64 (2 train + 1 val sequence of 6 frames) under ``root``."""
    from data_prep.synthetic import ensure_synthetic_shards

    ensure_synthetic_shards(root, sequences=2, frames=6, val_sequences=1, seed=0, height=32, width=64)
    return str(root)


def quick_overrides(tmp_path, shards: str, *extra: str) -> list[str]:
    """Quickstart preset on the 32x64 test shards, one training and one validation batch, no workers."""
    return [
        "preset=quickstart", f"paths.root_dir={tmp_path}", f"paths.data_dir={shards}", f"paths.run_dir={tmp_path}/run",
        "data.resolution=null", "data.num_workers=0", "data.val_clips=1", "data.random_resize=[1.0,1.0]",
        "stage.quickstart.batch_size=1", "+trainer.fast_dev_run=true", "trainer.enable_model_summary=false",
        "callbacks.progress.refresh_rate=0", *extra,
    ]
