"""Fault tolerance: a checkpoint on preemption (SIGTERM) and RNG state inside every checkpoint.

Lightning turns SIGTERM into ``SIGTERMException`` at the next batch boundary (on every rank); on SLURM its
``SLURMEnvironment(auto_requeue=True)`` handles SIGUSR1 (save + requeue). :class:`PreemptionCheckpoint`
writes ``last.ckpt`` when that exception arrives, so ``resume=RUN_DIR`` continues from the same global step,
optimiser and scheduler state. :class:`RNGStateCheckpoint` stores and restores the Python, NumPy and torch
RNG states so a resumed run draws the same random numbers it would have drawn.
"""

from __future__ import annotations

import logging
import random
import signal
from pathlib import Path

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities.exceptions import SIGTERMException

log = logging.getLogger(__name__)

__all__ = ["PreemptionCheckpoint", "RNGStateCheckpoint"]


class PreemptionCheckpoint(L.Callback):
    """On SIGTERM (or SIGUSR1 outside SLURM) save ``<dirpath>/last.ckpt`` and stop cleanly."""

    def __init__(self, dirpath: str, filename: str = "last.ckpt", handle_sigusr1: bool = True) -> None:
        self.path = Path(dirpath) / filename
        self.handle_sigusr1 = handle_sigusr1

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        on_slurm = type(getattr(trainer.strategy, "cluster_environment", None)).__name__ == "SLURMEnvironment"
        if self.handle_sigusr1 and not on_slurm and hasattr(signal, "SIGUSR1"):
            # treat SIGUSR1 (a common "about to be preempted" signal) like SIGTERM
            def forward(signum, frame):
                trainer._signal_connector._sigterm_notifier_fn(signum, frame)

            try:
                signal.signal(signal.SIGUSR1, forward)
            except ValueError:  # not the main thread
                log.warning("PreemptionCheckpoint: cannot install a SIGUSR1 handler outside the main thread")

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        if isinstance(exception, SIGTERMException):
            trainer.save_checkpoint(str(self.path))
            log.warning("Preempted at global step %d: checkpoint written to %s", trainer.global_step, self.path)


class RNGStateCheckpoint(L.Callback):
    """Save the Python/NumPy/torch RNG states in checkpoints and restore them on resume."""

    @staticmethod
    def _numpy_state() -> tuple:
        # plain types and tensors only, so Lightning's weights_only checkpoint loading accepts it
        name, keys, pos, has_gauss, gauss = np.random.get_state()
        return (str(name), torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss))

    def state_dict(self) -> dict:
        return {
            "python": random.getstate(),
            "numpy": self._numpy_state(),
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        }

    def load_state_dict(self, state_dict: dict) -> None:
        random.setstate(state_dict["python"])
        name, keys, pos, has_gauss, gauss = state_dict["numpy"]
        np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
        torch.set_rng_state(state_dict["torch"])
        if state_dict.get("cuda") and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state_dict["cuda"])
