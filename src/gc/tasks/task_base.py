"""Shared LightningModule plumbing: optimiser from ``_partial_`` factories, bad-batch guard, step logging.

Subclasses implement ``trainable_parameters()`` and call :meth:`TrainTask.guard_loss` on their loss. Logged:
``train/grad_norm`` (before clipping), ``train/skipped_batches`` and ``train/data_skipped`` (corrupt samples
the loader skipped, summed over this rank's DataLoader workers); ``val/nonfinite_pred`` with the validation metrics. The learning rate (``train/lr``, the
scheduler's name), throughput and device memory come from Lightning's monitors (``conf/callbacks``).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import lightning as L
import torch
from torch import nn

from .sharding import clip_sharded_gradients, global_grad_norm, is_sharded
from .step_rng import micro_batch

__all__ = ["TrainTask", "describe_factory", "plain"]

log = logging.getLogger(__name__)


def plain(value: Any) -> Any:
    """Config containers (DictConfig, ListConfig, tuples) -> plain ``dict`` / ``list`` (for hparams and JSON)."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return [plain(v) for v in value]
    return value


def describe_factory(factory: Callable | None) -> dict | None:
    """A ``functools.partial`` (Hydra ``_partial_``) as ``{"target": "module.Name", **keywords}`` for hparams."""
    if factory is None:
        return None
    func = factory.func if isinstance(factory, functools.partial) else factory
    keywords = factory.keywords if isinstance(factory, functools.partial) else {}
    return {"target": f"{func.__module__}.{getattr(func, '__qualname__', repr(func))}", **plain(keywords)}


class TrainTask(L.LightningModule):
    """Base task. ``optimizer(params=...)`` and ``scheduler(optimizer=...)`` are ``_partial_`` factories.

    :param max_skipped_batches: a run stops (RuntimeError) once more batches than this had a non-finite loss
        or gradient.
    """

    def __init__(self, optimizer: Callable, scheduler: Callable | None = None, max_skipped_batches: int = 100):
        super().__init__()
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.max_skipped_batches = int(max_skipped_batches)
        self.skipped_batches = 0
        self._loss_skipped = False
        self._data_skipped: dict[int, int] = {}  # DataLoader worker id -> its running count of skipped samples

    # -- optimisation -----------------------------------------------------------------------------------

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Parameters the optimiser updates (default: every parameter with ``requires_grad``)."""
        return [p for p in self.parameters() if p.requires_grad]

    def configure_optimizers(self):
        params = self.trainable_parameters()
        if not params:
            raise ValueError(f"{type(self).__name__}: no trainable parameters (check the stage's freezing options)")
        missing = {id(p) for p in self.parameters() if p.requires_grad} - {id(p) for p in params}
        if missing:
            raise ValueError(f"{type(self).__name__}: {len(missing)} parameters require grad but are not optimised")
        optimizer = self.optimizer_factory(params=params)
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        # the name is what LearningRateMonitor logs the learning rate as
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step", "name": "train/lr"}}

    # -- bad batches ------------------------------------------------------------------------------------

    def _count_skipped(self, reason: str) -> None:
        self.skipped_batches += 1
        log.warning("step %d: skipped batch %d (%s)", self.global_step, self.skipped_batches, reason)
        if self.skipped_batches > self.max_skipped_batches:
            raise RuntimeError(
                f"{self.skipped_batches} batches had a non-finite loss or gradient (limit "
                f"model.max_skipped_batches={self.max_skipped_batches}); stopping. Check the data (corrupt depth?) "
                "and the learning rate, or resume from the last good checkpoint with resume=RUN_DIR."
            )

    def guard_loss(self, loss: torch.Tensor) -> torch.Tensor | None:
        """``loss`` if finite; otherwise count the batch and return None (single process: Lightning skips it).

        Under DDP the non-finite loss is returned: every rank then sees a non-finite gradient after the
        all-reduce, and :meth:`on_before_optimizer_step` drops the step on all ranks alike.
        """
        if bool(torch.isfinite(loss)):
            return loss
        self._count_skipped(f"non-finite loss {float(loss.detach())}")
        self._loss_skipped = True
        self.log("train/skipped_batches", float(self.skipped_batches), on_step=True, rank_zero_only=True)
        return loss if self.trainer.world_size > 1 else None

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        grads = [p.grad for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
        if not grads:
            return
        norm = global_grad_norm(self._trainer, grads)  # all ranks decide alike, sharded (FSDP) or not
        if not math.isfinite(float(norm)):
            if not self._loss_skipped:  # a non-finite loss was counted already
                self._count_skipped(f"non-finite gradient norm {float(norm)}")
            for group in optimizer.param_groups:
                for p in group["params"]:
                    p.grad = None  # optimisers skip parameters without a gradient: no update this step
            return
        self.log("train/grad_norm", norm, on_step=True, prog_bar=False)
        self.log("train/skipped_batches", float(self.skipped_batches), on_step=True)

    def configure_gradient_clipping(self, optimizer: torch.optim.Optimizer, gradient_clip_val: float | None = None,
                                    gradient_clip_algorithm: str | None = None) -> None:
        """``trainer.gradient_clip_val`` by norm; under FSDP over the whole sharded model (Lightning's FSDP
        precision plugin refuses norm clipping, since it has no handle on the root module)."""
        if gradient_clip_val and is_sharded(self._trainer) and gradient_clip_algorithm in (None, "norm"):
            clip_sharded_gradients(self.trainer, float(gradient_clip_val))
            return
        super().configure_gradient_clipping(optimizer, gradient_clip_val, gradient_clip_algorithm)

    # -- data counters ----------------------------------------------------------------------------------

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if micro_batch(self._trainer, batch_idx) == 0:
            # a new optimiser step: a non-finite loss of any of its micro-batches is counted once, in guard_loss,
            # so on_before_optimizer_step does not count the step again (under DDP the other ranks count it there)
            self._loss_skipped = False
        skipped = batch.get("data_skipped") if isinstance(batch, Mapping) else None
        if skipped is not None:
            before = sum(self._data_skipped.values())
            worker, count = (int(v) for v in skipped)
            self._data_skipped[worker] = count
            total = sum(self._data_skipped.values())
            if total > before:
                log.warning("the training loader has skipped %d corrupt samples so far (this rank's workers)", total)
            self.log("train/data_skipped", float(total), on_step=True)

    # -- validation metrics ----------------------------------------------------------------------------

    def log_val_terms(self, metrics: dict, batch: dict, batch_size: int) -> bool:
        """Log a validation batch's loss terms (epoch means, synced over ranks); returns whether to score it.

        A stand-in batch (``batch["val_pad"]``, :class:`gcrafter.data.stream.ValStream`) logs the same keys with
        weight 0: Lightning syncs a key only where every rank logged it, and the sums leave the stand-in out."""
        scored = not batch.get("val_pad", False)
        if not scored:
            metrics = {k: torch.zeros_like(torch.as_tensor(v, dtype=torch.float32)) for k, v in metrics.items()}
        self.log_dict(metrics, on_epoch=True, batch_size=batch_size if scored else 0, sync_dist=True)
        return scored

    def log_video_metrics(self, metric, **log_kwargs) -> dict[str, torch.Tensor]:
        """Compute and reset a :mod:`gcrafter.metrics` video metric (already synchronised over ranks), log its
        means as ``val/<key>`` and ``val/nonfinite_pred`` (GT-valid pixels predicted NaN/inf, which the means leave
        out), warning when there are any; returns the computed values."""
        results = metric.compute()
        metric.reset()
        values = {f"val/{k}": results[k].float() for k in metric.keys}
        values["val/nonfinite_pred"] = results["nonfinite_pred"].float()
        self.log_dict(values, **log_kwargs)
        bad = int(results["nonfinite_pred"])
        if bad and not self.trainer.sanity_checking:
            log.warning("step %d: validation predicted NaN/inf at %d valid pixels; val/%s leave them out",
                        self.global_step, bad, "/".join(metric.keys))
        return results

    # -- checkpoint state -------------------------------------------------------------------------------

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["skipped_batches"] = self.skipped_batches

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.skipped_batches = int(checkpoint.get("skipped_batches", 0))
