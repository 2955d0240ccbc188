"""The pose objective: settings, optimisation state, residuals at a state and the robust cost (solved by ``lm``)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .intrinsics import focal_scale_intrinsics
from .residuals import BEHIND_PENALTY, Pairs, pair_residuals, robust_loss

__all__ = ["PoseConfig", "PoseState", "state_residuals", "pair_cost", "total_cost"]


@dataclass
class PoseConfig:
    """Optimisation settings (angles in radians, translations in units of the median depth)."""

    loss: str = "cauchy"  # "cauchy" (redescending: shrugs off unmasked movers), "huber" or "l2"
    delta: float = 1.0  # robust-loss scale (pixels)
    depth_weight: float = 0.1  # weight of the relative-depth residual (in focal-length pixels)
    init: str = "procrustes"  # "procrustes" (chained consecutive-frame fits) or "identity"
    optimize_focal: bool = False  # one shared focal scale on all frames' fx, fy
    optimize_depth_scale: bool = False  # one depth scale per frame (frame 0 fixed); absorbs flicker
    lm_iters: int = 50  # Levenberg-Marquardt iterations at most
    lm_tol: float = 1e-10  # stop when the relative cost decrease falls below this
    chunk: int = 65536  # pairs per chunk when building the normal equations
    dtype: torch.dtype = torch.float64


@dataclass
class PoseState:
    R: torch.Tensor  # [T, 3, 3] camera-to-world rotations
    t: torch.Tensor  # [T, 3]
    log_s: torch.Tensor  # [T] per-frame log depth scale (0 for frame 0)
    log_f: torch.Tensor  # [] shared log focal scale


def state_residuals(state: PoseState, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig, q: torch.Tensor | None = None, scale: float = 1.0):
    """Residuals ``[P, 3]`` and in-front mask ``[P]`` at ``state``, as functions of local increments ``q``.

    ``q [P, C]`` = (rotation i, translation i, rotation j, translation j[, log s_i, log s_j][, log f]);
    rotations enter to first order (see :func:`~gcrafter.poses.residuals.pair_residuals`), so values and
    Jacobians are exact at ``q = 0``, where the solver takes them.
    """
    fi, fj = pairs.fi, pairs.fj
    sel = torch.index_select
    R_i, R_j = sel(state.R, 0, fi), sel(state.R, 0, fj)  # [P, 3, 3]
    t_i, t_j = sel(state.t, 0, fi), sel(state.t, 0, fj)  # [P, 3]
    ls_i, ls_j = sel(state.log_s, 0, fi), sel(state.log_s, 0, fj)  # [P]
    lf = state.log_f.expand_as(ls_i)
    w_i = w_j = None
    if q is not None:
        w_i, w_j = q[:, 0:3], q[:, 6:9]
        t_i, t_j = t_i + scale * q[:, 3:6], t_j + scale * q[:, 9:12]
        k = 12
        if cfg.optimize_depth_scale:
            ls_i, ls_j, k = ls_i + q[:, k], ls_j + q[:, k + 1], k + 2
        if cfg.optimize_focal:
            lf = lf + q[:, k]
    f = torch.exp(lf)
    K_i = focal_scale_intrinsics(sel(K0, 0, fi), f)
    K_j = focal_scale_intrinsics(sel(K0, 0, fj), f)
    return pair_residuals(R_i, t_i, R_j, t_j, torch.exp(ls_i), torch.exp(ls_j), K_i, K_j, pairs, cfg.depth_weight, w_i, w_j)


def pair_cost(r: torch.Tensor, front: torch.Tensor, cfg: PoseConfig) -> torch.Tensor:
    r2 = torch.where(front, (r * r).sum(-1), torch.full_like(r[:, 0], BEHIND_PENALTY))
    return robust_loss(r2, cfg.loss, cfg.delta).sum()


def total_cost(state: PoseState, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig) -> float:
    total = 0.0
    for a in range(0, pairs.num, cfg.chunk):
        r, front = state_residuals(state, pairs.chunk(a, a + cfg.chunk), K0, cfg)
        total += float(pair_cost(r, front, cfg))
    return total / max(pairs.num, 1)
