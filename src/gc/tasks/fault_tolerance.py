"""Fault tolerance: a checkpoint on preemption (SIGTERM) and RNG state inside every checkpoint.

Lightning's own signal handling turns SIGTERM into ``SIGTERMException`` at the next batch boundary (on every
rank); on SLURM, ``SLURMEnvironment(auto_requeue=True)`` (``trainer=ddp_multinode``) handles the requeue
signal (save + ``scontrol requeue``). :class:`PreemptionCheckpoint` reacts to that exception (or to
``trainer.received_sigterm``, Lightning's public flag) in the ``on_exception`` hook: it writes ``last.ckpt``, so
``resume=RUN_DIR`` continues from the same global step, optimiser and scheduler state. (Lightning's
``OnExceptionCheckpoint`` would do the same, but as a second ``Checkpoint`` callback it stops
``ModelCheckpoint(save_last=True)`` from writing ``last.ckpt`` in Lightning 2.6.) Outside SLURM it re-raises SIGUSR1 (a common "about to be preempted"
signal) as SIGTERM, so Lightning's handler sees it. :class:`RNGStateCheckpoint` stores and restores the
Python, NumPy and torch RNG states so a resumed run draws the same random numbers it would have drawn.
"""

from __future__ import annotations

import logging
import random
import signal
from pathlib import Path

import lightning as L
import numpy as np
import torch
from lightning.pytorch.plugins.environments import SLURMEnvironment
from lightning.pytorch.utilities.exceptions import SIGTERMException

log = logging.getLogger(__name__)

__all__ = ["PreemptionCheckpoint", "RNGStateCheckpoint"]


def _sigusr1_as_sigterm(signum, frame) -> None:
    signal.raise_signal(signal.SIGTERM)


class PreemptionCheckpoint(L.Callback):
    """On SIGTERM (or SIGUSR1 outside SLURM) save ``<dirpath>/<filename>`` and stop cleanly, also when the
    signal's first effect is another exception (DataLoader workers killed by the same signal); other
    exceptions write nothing (a crashed step is no state to resume from)."""

    def __init__(self, dirpath: str, filename: str = "last.ckpt", handle_sigusr1: bool = True) -> None:
        self.path = Path(dirpath) / filename
        self.handle_sigusr1 = handle_sigusr1

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        on_slurm = isinstance(getattr(trainer.strategy, "cluster_environment", None), SLURMEnvironment)
        if self.handle_sigusr1 and not on_slurm and hasattr(signal, "SIGUSR1"):
            try:
                signal.signal(signal.SIGUSR1, _sigusr1_as_sigterm)
            except ValueError:  # not the main thread
                log.warning("PreemptionCheckpoint: cannot install a SIGUSR1 handler outside the main thread")

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        # also an error the signal caused (DataLoader workers killed by the same job-wide SIGTERM)
        if isinstance(exception, SIGTERMException) or trainer.received_sigterm:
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
