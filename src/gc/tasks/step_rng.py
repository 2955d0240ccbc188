"""Per-rank, per-step random generators for the training noise (EDM sigma and the latent noise).

Each micro-batch draws from a fresh ``torch.Generator`` seeded by ``(seed, rank, step, micro)``: ``seed`` is
the run's seed (``L.seed_everything`` exports it as ``PL_GLOBAL_SEED`` to every rank), ``rank`` the global
rank, ``step`` the optimiser step (``trainer.global_step``) and ``micro`` the micro-batch within that step's
gradient accumulation (Lightning's own count, ``batch_idx % accumulate_grad_batches``). So ranks draw
different noise, a run is reproducible, and a run resumed from a checkpoint draws exactly what the
uninterrupted run would have drawn (nothing depends on how many numbers were drawn before).
"""

from __future__ import annotations

import os

import lightning as L
import numpy as np
import torch

__all__ = ["seed_for", "step_generator", "training_generator"]


def seed_for(seed: int, rank: int, step: int, micro: int = 0) -> int:
    """A 63-bit generator seed mixing ``(seed, rank, step, micro)`` (NumPy's SeedSequence hash)."""
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(rank), int(step), int(micro)]).generate_state(2)
    return int((int(state[0]) << 31) ^ int(state[1])) & ((1 << 63) - 1)


def step_generator(seed: int, rank: int, step: int, micro: int = 0,
                   device: torch.device | str = "cpu") -> torch.Generator:
    """A generator on ``device`` seeded by ``(seed, rank, step, micro)``."""
    return torch.Generator(device=device).manual_seed(seed_for(seed, rank, step, micro))


def training_generator(module: L.LightningModule, batch_idx: int, device: torch.device | str) -> torch.Generator:
    """The generator of ``module``'s current training micro-batch (``batch_idx`` as ``training_step`` gets it)."""
    trainer = module.trainer
    seed = int(os.environ.get("PL_GLOBAL_SEED", 0))
    micro = batch_idx % max(1, int(trainer.accumulate_grad_batches))
    return step_generator(seed, trainer.global_rank, trainer.global_step, micro, device)
