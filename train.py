"""Composition root: compose the config, build the objects, run ``Trainer.fit``.

    python train.py +experiment=vae_stage1 preset=quickstart
    python train.py -m +experiment=vae_stage1 +sweep=vae_ablation
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import lightning as L
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf, open_dict

from gcrafter.config_checks import ConfigError, validate_config
from gcrafter.hydra_glue import instantiate_group
from gcrafter.runs import EXPORT_DIR, read_run_info, resolve_init_from, resume_checkpoint, write_run_info

log = logging.getLogger("train")


def prepare_run_dir(cfg: DictConfig) -> Path:
    """Fill ``paths.run_dir`` from Hydra's run directory (or keep an explicit one) and create it."""
    with open_dict(cfg):
        if cfg.paths.run_dir is None:
            cfg.paths.run_dir = HydraConfig.get().runtime.output_dir
    run_dir = Path(cfg.paths.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


def train(cfg: DictConfig) -> dict:
    """Train one stage; returns the final logged metrics (floats)."""
    validate_config(cfg)
    run_dir = prepare_run_dir(cfg)
    previous = read_run_info(run_dir)
    if previous.get("status") == "finished":  # a re-launched sweep skips the runs it already finished
        log.info("%s already finished (run.json); skipping", run_dir)
        return previous.get("metrics", {})
    try:
        init_from = resolve_init_from(cfg.init_from, Path(cfg.paths.output_root), cfg.stage.previous, cfg.preset_name)
    except FileNotFoundError as err:  # the predecessor stage is missing: name the key
        raise ConfigError(str(err)) from err
    # resume=RUN_DIR, or an interrupted run re-launched into its own directory (sweeps, requeued jobs)
    ckpt_path = resume_checkpoint(cfg.resume or (str(run_dir) if (run_dir / "checkpoints/last.ckpt").is_file() else None))
    L.seed_everything(cfg.seed, workers=True)
    OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
    write_run_info(run_dir, stage=cfg.stage.name, preset=cfg.preset_name, status="running",
                   init_from=str(init_from) if init_from else None)

    log.info("Instantiating datamodule <%s>", cfg.data._target_)
    datamodule = instantiate(cfg.data)
    log.info("Instantiating task <%s> (init_from=%s)", cfg.model._target_, init_from)
    task = instantiate(cfg.model, init_from=str(init_from) if init_from else None)
    trainer: L.Trainer = instantiate(
        cfg.trainer, callbacks=instantiate_group(cfg.get("callbacks"), "callback"),
        logger=instantiate_group(cfg.get("logger"), "logger") or False,
    )
    try:
        trainer.fit(task, datamodule=datamodule, ckpt_path=str(ckpt_path) if ckpt_path else None)
    except SIGTERMException:  # PreemptionCheckpoint has written checkpoints/last.ckpt
        write_run_info(run_dir, status="preempted", global_step=trainer.global_step)
        log.warning("Preempted at step %d; continue with resume=%s", trainer.global_step, run_dir)
        raise SystemExit(143) from None  # 128 + SIGTERM, as a killed job reports

    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if getattr(v, "numel", lambda: 1)() == 1}
    if trainer.is_global_zero:
        task.export(run_dir / EXPORT_DIR)
        write_run_info(run_dir, status="finished", finished_at=time.time(), global_step=trainer.global_step,
                       metrics=metrics)
        log.info("Finished %s: %s; exported to %s", cfg.stage.name, run_dir, run_dir / EXPORT_DIR)
    return metrics


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    metrics = train(cfg)
    return metrics.get("val/rel_p")


if __name__ == "__main__":
    main()
