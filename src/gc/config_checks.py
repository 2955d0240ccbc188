"""Start-of-run checks of a composed config; every error names the offending key."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

__all__ = ["ConfigError", "validate_config"]


class ConfigError(ValueError):
    """A config value is missing or out of range; the message names the key."""




def validate_config(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` for a config that cannot run (no experiment, bad ranges, ...)."""
    if cfg.get("model") is None or OmegaConf.is_missing(cfg, "stage.name"):
        raise ConfigError("no experiment selected: run `python train.py +experiment=vae_stage1` "
                          "(or vae_stage2, unet_stage1, unet_stage2)")
    frames = list(cfg.stage.frames)
    if len(frames) != 2 or not 1 <= frames[0] <= frames[1]:
        raise ConfigError(f"stage.frames must be [T_min, T_max] with 1 <= T_min <= T_max, got {frames}")
    for key in ("stage.max_steps", "stage.batch_size"):
        value = OmegaConf.select(cfg, key)
        if not isinstance(value, int) or value < 1:
            raise ConfigError(f"{key} must be a positive integer, got {value!r}")
