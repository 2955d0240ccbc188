"""Levenberg-Marquardt on IRLS-weighted normal equations (dense, ``6 (T - 1)`` pose unknowns).

Per-pair Jacobians come from autograd with respect to local increments (each residual depends only on
its two frames' unknowns); the normal equations are assembled per frame pair with one small GEMM.
"""

from __future__ import annotations

import roma
import torch
from tqdm.auto import tqdm

from .objective import PoseConfig, PoseState, state_residuals, total_cost
from .residuals import Pairs, robust_weight

__all__ = ["solve_lm"]


def _local_index(pairs: Pairs, T: int, cfg: PoseConfig) -> tuple[torch.Tensor, int]:
    """Global unknown index of each pair's ``C`` local increments ``[P, C]`` (``D`` = frozen), and ``D``.

    Unknowns: 6 per frame 1..T-1 (rotation, translation), then the focal scale, then T-1 depth scales.
    """
    D = 6 * (T - 1)
    base_f = base_s = None
    if cfg.optimize_focal:
        base_f, D = D, D + 1
    if cfg.optimize_depth_scale:
        base_s, D = D, D + (T - 1)
    ar6 = torch.arange(6)
    cols = [torch.where((f > 0)[:, None], 6 * (f[:, None] - 1) + ar6, torch.full((f.numel(), 6), D)) for f in (pairs.fi, pairs.fj)]
    if base_s is not None:
        cols += [torch.where(f > 0, base_s + f - 1, torch.full_like(f, D))[:, None] for f in (pairs.fi, pairs.fj)]
    if base_f is not None:
        cols.append(torch.full((pairs.num, 1), base_f))
    return torch.cat(cols, 1), D  # [P, C]


def _apply(state: PoseState, step: torch.Tensor, T: int, cfg: PoseConfig, scale: float) -> PoseState:
    """``state`` moved by the global increment ``step [D]``."""
    pose = step[: 6 * (T - 1)].reshape(T - 1, 6)
    R = torch.cat([state.R[:1], roma.rotvec_to_rotmat(pose[:, :3]) @ state.R[1:]])
    t = torch.cat([state.t[:1], state.t[1:] + scale * pose[:, 3:]])
    k = 6 * (T - 1)
    log_f = state.log_f
    if cfg.optimize_focal:
        log_f, k = log_f + step[k], k + 1
    log_s = state.log_s
    if cfg.optimize_depth_scale:
        log_s = torch.cat([log_s[:1], log_s[1:] + step[k : k + T - 1]])
    return PoseState(R, t, log_s, log_f)


def _group_chunks(pairs: Pairs, T: int, chunk: int) -> tuple[Pairs, torch.Tensor, list[tuple[int, int, int, int]]]:
    """Pairs sorted by frame pair ``(fi, fj)``, group sizes ``[G]``, and chunks at group boundaries.

    All pairs of a group touch the same unknowns, so a group's normal-equation block is one small GEMM.
    Chunks are ``(first pair, end pair, first group, end group)`` of about ``chunk`` pairs.
    """
    gid = pairs.fi * T + pairs.fj
    order = torch.argsort(gid, stable=True)
    pairs = pairs.select(order)
    _, counts = torch.unique_consecutive(gid[order], return_counts=True)
    ends = torch.cumsum(counts, 0).tolist()
    chunks, a, g0 = [], 0, 0
    for g, e in enumerate(ends):
        if e - a >= chunk or g == len(ends) - 1:
            chunks.append((a, e, g0, g + 1))
            a, g0 = e, g + 1
    return pairs, counts, chunks


def solve_lm(state: PoseState, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig, scale: float, progress: bool,
             cost: float | None = None) -> tuple[PoseState, list[float]]:
    """Levenberg-Marquardt with IRLS weights of the robust loss; dense normal equations (``D ~ 6 T``).
    ``cost``: ``total_cost`` of ``state`` when the caller has it (saves a residual pass)."""
    T = state.R.shape[0]
    pairs, counts, chunks = _group_chunks(pairs, T, cfg.chunk)
    idx, D = _local_index(pairs, T, cfg)
    C = idx.shape[1]
    starts = torch.cumsum(counts, 0) - counts
    if cost is None:
        cost = total_cost(state, pairs, K0, cfg)
    history, lam = [cost], 1e-4
    bar = tqdm(range(cfg.lm_iters), desc="poses (lm)", disable=not progress)
    for _ in bar:
        H = torch.zeros((D + 1) * (D + 1), dtype=cfg.dtype)
        g = torch.zeros(D + 1, dtype=cfg.dtype)
        for a, b, g0, g1 in chunks:
            ch = pairs.chunk(a, b)
            q = torch.zeros(ch.num, C, dtype=cfg.dtype, requires_grad=True)
            r, front = state_residuals(state, ch, K0, cfg, q, scale)  # [n, 3]
            J = torch.stack(
                [torch.autograd.grad(r[:, k].sum(), q, retain_graph=k < 2)[0] for k in range(3)], 1
            )  # [n, 3, C]: each residual depends only on its own pair's increments
            r = r.detach()
            w = robust_weight((r * r).sum(-1), cfg.loss, cfg.delta) * front  # [n]
            Jw = J * w[:, None, None]
            ix = idx[a:b]
            g.index_add_(0, ix.reshape(-1), (Jw * r[:, :, None]).sum(1).reshape(-1))
            blocks = []
            for k in range(g0, g1):  # one GEMM per frame pair
                s0, s1 = int(starts[k]) - a, int(starts[k] + counts[k]) - a
                blocks.append(Jw[s0:s1].reshape(-1, C).T @ J[s0:s1].reshape(-1, C))  # [C, C]
            gix = idx[starts[g0:g1]]  # [G, C] unknowns of each group
            flat = (gix[:, :, None] * (D + 1) + gix[:, None, :]).reshape(-1)
            H.index_add_(0, flat, torch.stack(blocks).reshape(-1))
        Hm = H.reshape(D + 1, D + 1)[:D, :D]
        gv = g[:D]
        diag = Hm.diagonal().clamp_min(1e-12)
        accepted = False
        for _try in range(12):
            A = Hm + torch.diag(lam * diag + 1e-12)
            step = torch.linalg.solve(A, -gv)
            cand = _apply(state, step, T, cfg, scale)
            new_cost = total_cost(cand, pairs, K0, cfg)
            if new_cost <= cost:
                accepted = True
                break
            lam *= 4.0
        if not accepted:
            break
        lam = max(lam / 3.0, 1e-9)
        decrease = cost - new_cost
        state, cost = cand, new_cost
        history.append(cost)
        bar.set_postfix(loss=f"{cost:.4g}")
        if decrease <= cfg.lm_tol * max(cost, 1e-30) or float(step.abs().max()) < 1e-12:
            break
    bar.close()
    return state, history
