"""Start-of-run checks of a composed config; every error names the offending key."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

__all__ = ["STAGE_MAX_FRAMES", "ConfigError", "validate_config"]

# Longest clip each stage is designed for (paper: images; [1, 8]; [1, 25]; [1, 110]); the VAE decoder of
# stage 2 sees at most the stored clip length.
STAGE_MAX_FRAMES = {"vae_stage1": 1, "vae_stage2": 150, "unet_stage1": 25, "unet_stage2": 110}


class ConfigError(ValueError):
    """A config value is missing or out of range; the message names the key."""


def _positive_int(cfg: DictConfig, key: str) -> None:
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, int) or value < 1:
        raise ConfigError(f"{key} must be a positive integer, got {value!r}")


def _check_frames(cfg: DictConfig, key: str, stage: str) -> None:
    frames = list(OmegaConf.select(cfg, key))
    if len(frames) != 2 or not 1 <= frames[0] <= frames[1]:
        raise ConfigError(f"{key} must be [T_min, T_max] with 1 <= T_min <= T_max, got {frames}")
    limit = STAGE_MAX_FRAMES.get(stage)
    if limit is not None and frames[1] > limit:
        raise ConfigError(f"{key}: {stage} trains on clips of at most {limit} frames, got T_max={frames[1]}")


def _check_benchmark_val(cfg: DictConfig, key: str = "callbacks.benchmark_val") -> None:
    """When validation on a benchmark subset is on: the callback's own checks (NAMEs, size, BENCH holding every
    NAME/filename_list.txt), raised as :class:`ConfigError`."""
    node = OmegaConf.select(cfg, key)
    if node is None or not node.get("enabled", False):
        return
    from gcrafter.tasks.benchmark_clips import (  # torch, h5py: lazily
        check_benchmark_root,
        check_names,
        check_size,
    )

    try:
        check_benchmark_root(node.get("root"), check_names(node.get("names")))
        check_size(node.get("size"))
    except (ValueError, FileNotFoundError) as err:
        raise ConfigError(str(err)) from err


def validate_config(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` for a config that cannot run (no experiment, bad ranges, missing paths)."""
    if cfg.get("model") is None or cfg.stage.get("name") in (None, "no_experiment"):
        raise ConfigError("no experiment selected: run `python train.py +experiment=vae_stage1` "
                          "(or vae_stage2, unet_stage1, unet_stage2)")
    stage = cfg.stage.name
    _check_frames(cfg, "stage.frames", stage)
    _check_frames(cfg, "stage.quickstart.frames", stage)
    for key in ("stage.max_steps", "stage.batch_size", "stage.val_every"):
        _positive_int(cfg, key)
    resolution = OmegaConf.select(cfg, "data.resolution")
    if resolution is not None and (len(resolution) != 2 or any(int(r) % 64 for r in resolution)):
        raise ConfigError(f"data.resolution must be [H, W], multiples of 64, got {list(resolution)}")
    if cfg.get("preset_name") == "full":
        svd_dir = OmegaConf.select(cfg, "svd.dir")
        if svd_dir is None:
            raise ConfigError("svd.dir is not set: the full preset needs a local Stable Video Diffusion folder "
                              "(svd.dir=PATH or GCRAFTER_SVD_DIR); use preset=quickstart for tiny random models")
        if not (Path(svd_dir) / "vae").is_dir():
            raise ConfigError(f"svd.dir={svd_dir}: expected a Stable Video Diffusion folder with vae/")
    _check_benchmark_val(cfg)
    data_root = OmegaConf.select(cfg, "data.root")
    if data_root is not None and not OmegaConf.select(cfg, "data.build_synthetic", default=False):
        if not Path(data_root).is_dir():
            raise ConfigError(f"data.root={data_root} does not exist: build shards with "
                              "`python -m data_prep build DATASET --root RAW --out SHARDS` (or paths.data_dir=...)")
