"""Training monitors shared by every stage: the batch plan line (once) and what Lightning's monitors count.

Throughput is Lightning's ``ThroughputMonitor`` (``conf/callbacks/default.yaml``) with :func:`clips_in_batch`
as its samples and :func:`frames_in_batch` as its items, so ``train/device/items_per_sec`` is frames per
second; device memory is Lightning's ``DeviceStatsMonitor``; the learning rate is ``LearningRateMonitor``
(``train/lr``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L

__all__ = ["BatchPlanLine", "FirstValidation", "clips_in_batch", "frames_in_batch"]


def clips_in_batch(batch: Any) -> int:
    """Clips (samples) in a training batch: ``rgb`` is ``[B, T, 3, H, W]``."""
    rgb = batch.get("rgb") if isinstance(batch, Mapping) else None
    return int(rgb.shape[0]) if rgb is not None else 1


def frames_in_batch(batch: Any) -> int:
    """Frames in a training batch: ``B x T`` of ``rgb [B, T, 3, H, W]``."""
    rgb = batch.get("rgb") if isinstance(batch, Mapping) else None
    return int(rgb.shape[0] * rgb.shape[1]) if rgb is not None else 1


class BatchPlanLine(L.Callback):
    """Print ``batch: P per device x D devices x A accumulation = G global`` at start and log
    ``train/batch_per_device`` and ``train/global_batch`` (from the DataModule's per-device batch and the
    trainer's world size and accumulation, i.e. what really runs)."""

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        per_device = getattr(trainer.datamodule, "batch_size", None)
        if per_device is None:
            return
        global_batch = per_device * trainer.world_size * trainer.accumulate_grad_batches
        pl_module.print(f"batch: {per_device} per device x {trainer.world_size} devices x "
                        f"{trainer.accumulate_grad_batches} accumulation = {global_batch} global")
        for lg in trainer.loggers:
            lg.log_metrics({"train/batch_per_device": per_device, "train/global_batch": global_batch}, 0)


class FirstValidation(L.Callback):
    """Keep the sanity-check validation's ``metric`` (a full validation before training, with
    ``trainer.num_sanity_val_steps=-1``) and log it as ``<metric>_first`` beside every later validation, so
    ``run.json`` holds the starting point next to the final value."""

    def __init__(self, metric: str = "val/rel_p") -> None:
        self.metric = metric
        self.first: float | None = None

    def on_sanity_check_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        value = trainer.callback_metrics.get(self.metric)
        if value is not None and self.first is None:
            self.first = float(value)
            pl_module.print(f"{self.metric}: {self.first:.4f} before training")

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.first is not None and not trainer.sanity_checking:
            pl_module.log(f"{self.metric}_first", self.first)

    def state_dict(self) -> dict:
        return {"first": self.first}

    def load_state_dict(self, state_dict: dict) -> None:
        self.first = state_dict.get("first")
