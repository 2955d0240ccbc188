"""Start-of-run checks of a composed config; every error names the offending key."""

from __future__ import annotations

import re
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationKeyError, InterpolationToMissingValueError, MissingMandatoryValue

__all__ = ["STAGE_MAX_FRAMES", "ConfigError", "validate_config"]

# Longest clip each stage is designed for (paper: images; [1, 8]; [1, 25]; [1, 110]); the VAE decoder of
# stage 2 sees at most the stored clip length.
STAGE_MAX_FRAMES = {"vae_stage1": 1, "vae_stage2": 150, "unet_stage1": 25, "unet_stage2": 110}


# The nodes train.py reads; helper keys outside them (``vae_no_alignment``, ``sweep_from``) matter only where used.
CONSUMED = ("stage", "model", "data", "trainer", "callbacks", "logger", "batch", "init_from", "resume")
_INTERPOLATION = re.compile(r"\$\{([\w.]+)\}")  # ${key.path}; resolver calls (${oc.env:...}) left out


class ConfigError(ValueError):
    """A config value is missing or out of range; the message names the key."""


def _raw(cfg: DictConfig, full_key: str):
    """The unresolved value at ``full_key`` (dotted, no list indices), or None."""
    parent, _, leaf = full_key.rpartition(".")
    try:
        node = OmegaConf.select(cfg, parent) if parent else cfg
        return OmegaConf.to_container(node, resolve=False).get(leaf)
    except Exception:  # noqa: BLE001 - only for the message
        return None


def _unset(cfg: DictConfig, name: str) -> bool:
    try:
        OmegaConf.select(cfg, name, throw_on_missing=True)
    except MissingMandatoryValue:
        return True
    return False


def _check_resolvable(cfg: DictConfig) -> None:
    """Every value train.py reads resolves: a ``???`` left unset, or an interpolation to a key that is not in the
    config (e.g. ``+unet_ablation=r1_no_alignment`` without ``vae_no_alignment``), raise naming both keys."""
    for top in CONSUMED:
        if top not in cfg:
            continue
        try:
            node = OmegaConf.select(cfg, top, throw_on_missing=True)
            if OmegaConf.is_config(node):
                OmegaConf.to_container(node, resolve=True, throw_on_missing=True)
        except InterpolationToMissingValueError as err:
            raw = str(_raw(cfg, err.full_key))
            unset = [k for k in _INTERPOLATION.findall(raw) if _unset(cfg, k)] or ["the key it names"]
            raise ConfigError(f"{err.full_key}={raw}: {unset[0]} is not set (??? in the config); "
                              f"pass {unset[0]}=VALUE") from None
        except InterpolationKeyError as err:
            raw = str(_raw(cfg, err.full_key))
            absent = [k for k in _INTERPOLATION.findall(raw) if OmegaConf.select(cfg, k, default=KeyError) is KeyError]
            name = absent[0] if absent else "the key it names"
            raise ConfigError(f"{err.full_key}={raw}: {name} is not in the config; add it with +{name}=VALUE "
                              f"or set {err.full_key}=VALUE directly") from None
        except MissingMandatoryValue as err:
            raise ConfigError(f"{err.full_key} is not set (??? in the config); pass {err.full_key}=VALUE") from None


def _check_shards(cfg: DictConfig) -> None:
    """Each ``data.datasets`` entry has ``<data.root>/<name>/<data.split>-*.tar`` (unless built on first use)."""
    from gcrafter.data.shards import ShardsNotFound, list_shards  # lazily, as the benchmark checks

    root, split = OmegaConf.select(cfg, "data.root"), OmegaConf.select(cfg, "data.split", default="train")
    build = OmegaConf.select(cfg, "data.build_synthetic", default=None)
    datasets = list(OmegaConf.select(cfg, "data.datasets", default=None) or {})
    problems = {}
    for name in datasets:
        if name == "synthetic" and build:
            continue
        try:
            list_shards(root, name, split)
        except ShardsNotFound as err:
            problems[name] = str(err)
    if problems:
        first = next(iter(problems.values()))
        raise ConfigError(
            f"data.datasets: {len(problems)} of {len(datasets)} have no {split}-*.tar shards under data.root={root} "
            f"(paths.data_dir): {', '.join(problems)}. {first}. Or train on those you have: "
            "data.datasets=null '+data.datasets={NAME: WEIGHT, ...}'")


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
    _check_resolvable(cfg)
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
    if data_root is not None:
        _check_shards(cfg)
