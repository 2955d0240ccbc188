"""Training monitors shared by every stage: batch sizes (once) and device memory.

Loss terms, lr, grad norm and frames/s are logged by :class:`gcrafter.tasks.task_base.TrainTask` itself.
"""

from __future__ import annotations

import lightning as L
import torch

__all__ = ["TrainingMonitor"]


class TrainingMonitor(L.Callback):
    """Log ``train/batch_per_device`` and ``train/global_batch`` at start; ``train/gpu_mem_gb`` on GPU."""

    def __init__(self, log_every_n_steps: int = 10) -> None:
        self.every = max(1, log_every_n_steps)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        per_device = getattr(trainer.datamodule, "batch_size", None)
        if per_device is None:
            return
        factor = trainer.world_size * trainer.accumulate_grad_batches
        pl_module.print(f"batch: {per_device} per device x {trainer.world_size} devices x "
                        f"{trainer.accumulate_grad_batches} accumulation = {per_device * factor} global")
        for lg in trainer.loggers:
            lg.log_metrics({"train/batch_per_device": per_device, "train/global_batch": per_device * factor}, 0)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if pl_module.device.type == "cuda" and (trainer.global_step + 1) % self.every == 0:
            mem = torch.cuda.max_memory_allocated(pl_module.device) / 2**30
            pl_module.log("train/gpu_mem_gb", mem, on_step=True, on_epoch=False, rank_zero_only=True)
