"""Camera poses from windowed correspondences and predicted depth (the supplement's objective).

Minimises ``sum rho(|r_ij|^2)`` over all ordered pairs of slots of every track row (see ``residuals``)
over per-frame camera-to-world rotations and translations, optionally one shared focal scale and one
depth scale per frame. Gauge: frame 0 is the identity (and keeps depth scale 1); the metric scale is the
point maps'. Two torch solvers: ``lm`` (Levenberg-Marquardt on IRLS-weighted normal equations, the
default: it converges in tens of iterations) and ``adam`` (Adam, then L-BFGS, on the same objective).
Initialisation chains closed-form Procrustes fits of consecutive frames' lifted 3D correspondences.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field

import torch
from tqdm.auto import tqdm

from .intrinsics import focal_scale_intrinsics
from .observations import Observations
from .residuals import BEHIND_PENALTY, Pairs, lift, pair_residuals, robust_loss, robust_weight
from .rotations import axis_angle_to_matrix, make_pose, matrix_to_rotation_6d, rotation_6d_to_matrix, umeyama

__all__ = ["PoseConfig", "PoseResult", "init_poses", "optimize_poses"]

log = logging.getLogger(__name__)


@dataclass
class PoseConfig:
    """Optimisation settings (angles in radians, translations in units of the median depth)."""

    solver: str = "lm"  # "lm" (Levenberg-Marquardt) or "adam" (Adam, then L-BFGS)
    loss: str = "cauchy"  # "cauchy" (redescending: shrugs off unmasked movers), "huber" or "l2"
    delta: float = 1.0  # robust-loss scale (pixels)
    depth_weight: float = 0.1  # weight of the relative-depth residual (in focal-length pixels)
    init: str = "procrustes"  # "procrustes" (chained consecutive-frame fits) or "identity"
    optimize_focal: bool = False  # one shared focal scale on all frames' fx, fy
    optimize_depth_scale: bool = False  # one depth scale per frame (frame 0 fixed); absorbs flicker
    lm_iters: int = 50
    lm_tol: float = 1e-10  # stop when the relative cost decrease falls below this
    rotation: str = "axis_angle"  # adam solver: "axis_angle" (increment on the initial rotation) or "6d"
    adam_iters: int = 300
    lr_rot: float = 2e-3
    lr_trans: float = 2e-3
    lr_scale: float = 1e-3
    lbfgs_iters: int = 100  # adam solver: 0 disables the L-BFGS refinement
    chunk: int = 65536  # pairs per chunk when building the normal equations
    dtype: torch.dtype = torch.float64


@dataclass
class PoseResult:
    """``c2w [T, 4, 4]``, ``K [T, 4]`` (after any focal scale), ``depth_scale [T]``, ``init_c2w``, stats."""

    c2w: torch.Tensor
    K: torch.Tensor
    depth_scale: torch.Tensor
    init_c2w: torch.Tensor
    stats: dict = field(default_factory=dict)


@dataclass
class _State:
    R: torch.Tensor  # [T, 3, 3] camera-to-world rotations
    t: torch.Tensor  # [T, 3]
    log_s: torch.Tensor  # [T] per-frame log depth scale (0 for frame 0)
    log_f: torch.Tensor  # [] shared log focal scale


def init_poses(obs: Observations, K: torch.Tensor, min_matches: int = 6) -> tuple[torch.Tensor, int]:
    """Chained relative poses from closed-form Procrustes fits between consecutive frames.

    Uses adjacent slots of every row; each fit is trimmed twice (drop residuals above 3x the median).
    Frames without ``min_matches`` correspondences to their predecessor repeat the previous motion.
    Returns ``(c2w [T, 4, 4], number of frames that fell back)``.
    """
    T, dt = obs.num_frames, obs.uv.dtype
    X = lift(obs.uv, obs.z, K.to(dt)[obs.frame])  # [M, L, 3]
    pair = obs.valid[:, :-1] & obs.valid[:, 1:] & (obs.frame[:, 1:] == obs.frame[:, :-1] + 1)  # [M, L-1]
    dst_all, src_all = X[:, :-1][pair], X[:, 1:][pair]  # [P, 3] in cameras t-1 and t
    tgt = obs.frame[:, 1:][pair]  # [P] frame t
    c2w = [torch.eye(4, dtype=dt)]
    rel_prev = torch.eye(4, dtype=dt)
    fallback = 0
    for t in range(1, T):
        sel = tgt == t
        if int(sel.sum()) < min_matches:
            rel, fallback = rel_prev, fallback + 1
        else:
            src, dst = src_all[sel], dst_all[sel]
            w = torch.ones(src.shape[0], dtype=dt)
            for _ in range(3):
                _, R, tr = umeyama(src, dst, w)
                res = (src @ R.T + tr - dst).norm(dim=-1)
                w = (res <= 3.0 * res[w > 0].median() + 1e-12).to(dt)
                if int(w.sum()) < min_matches:
                    break
            rel = make_pose(R, tr)
        c2w.append(c2w[-1] @ rel)
        rel_prev = rel
    return torch.stack(c2w), fallback  # [T, 4, 4]


def _residuals(state: _State, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig, q: torch.Tensor | None = None, scale: float = 1.0):
    """Residuals ``[P, 3]`` and in-front mask ``[P]`` at ``state``, or at ``state + q`` (local increments).

    ``q [P, C]`` = (rotation i, translation i, rotation j, translation j[, log s_i, log s_j][, log f]).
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


def _cost(r: torch.Tensor, front: torch.Tensor, cfg: PoseConfig) -> torch.Tensor:
    r2 = torch.where(front, (r * r).sum(-1), torch.full_like(r[:, 0], BEHIND_PENALTY))
    return robust_loss(r2, cfg.loss, cfg.delta).sum()


def _total_cost(state: _State, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig) -> float:
    total = 0.0
    for a in range(0, pairs.num, cfg.chunk):
        r, front = _residuals(state, pairs.chunk(a, a + cfg.chunk), K0, cfg)
        total += float(_cost(r, front, cfg))
    return total / max(pairs.num, 1)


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


def _apply(state: _State, step: torch.Tensor, T: int, cfg: PoseConfig, scale: float) -> _State:
    """``state`` moved by the global increment ``step [D]``."""
    pose = step[: 6 * (T - 1)].reshape(T - 1, 6)
    R = torch.cat([state.R[:1], axis_angle_to_matrix(pose[:, :3]) @ state.R[1:]])
    t = torch.cat([state.t[:1], state.t[1:] + scale * pose[:, 3:]])
    k = 6 * (T - 1)
    log_f = state.log_f
    if cfg.optimize_focal:
        log_f, k = log_f + step[k], k + 1
    log_s = state.log_s
    if cfg.optimize_depth_scale:
        log_s = torch.cat([log_s[:1], log_s[1:] + step[k : k + T - 1]])
    return _State(R, t, log_s, log_f)


def _solve_lm(state: _State, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig, scale: float, progress: bool) -> tuple[_State, list[float]]:
    """Levenberg-Marquardt with IRLS weights of the robust loss; dense normal equations (``D ~ 6 T``)."""
    T = state.R.shape[0]
    idx, D = _local_index(pairs, T, cfg)
    cost = _total_cost(state, pairs, K0, cfg)
    history, lam = [cost], 1e-4
    bar = tqdm(range(cfg.lm_iters), desc="poses (lm)", disable=not progress)
    for _ in bar:
        H = torch.zeros((D + 1) * (D + 1), dtype=cfg.dtype)
        g = torch.zeros(D + 1, dtype=cfg.dtype)
        for a in range(0, pairs.num, cfg.chunk):
            ch = pairs.chunk(a, a + cfg.chunk)
            q = torch.zeros(ch.num, idx.shape[1], dtype=cfg.dtype, requires_grad=True)
            r, front = _residuals(state, ch, K0, cfg, q, scale)  # [n, 3]
            J = torch.stack(
                [torch.autograd.grad(r[:, k].sum(), q, retain_graph=k < 2)[0] for k in range(3)], 1
            )  # [n, 3, C]: each residual depends only on its own pair's increments
            r = r.detach()
            w = robust_weight((r * r).sum(-1), cfg.loss, cfg.delta) * front  # [n]
            Jw = J * w[:, None, None]
            Hl = (Jw[:, :, :, None] * J[:, :, None, :]).sum(1)  # [n, C, C]
            gl = (Jw * r[:, :, None]).sum(1)  # [n, C]
            ix = idx[a : a + ch.num]
            H.index_add_(0, (ix[:, :, None] * (D + 1) + ix[:, None, :]).reshape(-1), Hl.reshape(-1))
            g.index_add_(0, ix.reshape(-1), gl.reshape(-1))
        Hm = H.reshape(D + 1, D + 1)[:D, :D]
        gv = g[:D]
        diag = Hm.diagonal().clamp_min(1e-12)
        accepted = False
        for _try in range(12):
            A = Hm + torch.diag(lam * diag + 1e-12)
            step = torch.linalg.solve(A, -gv)
            cand = _apply(state, step, T, cfg, scale)
            new_cost = _total_cost(cand, pairs, K0, cfg)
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


class _Model(torch.nn.Module):
    """Adam/L-BFGS parameters around an initial state; frame 0 stays the identity."""

    def __init__(self, init: _State, scene_scale: float, cfg: PoseConfig):
        super().__init__()
        T = init.R.shape[0]
        self.cfg, self.scene_scale, self.init = cfg, scene_scale, init
        if cfg.rotation == "axis_angle":
            self.rot = torch.nn.Parameter(torch.zeros(T - 1, 3, dtype=cfg.dtype))
        elif cfg.rotation == "6d":
            self.rot = torch.nn.Parameter(matrix_to_rotation_6d(init.R[1:]).clone())
        else:
            raise ValueError(f"unknown rotation parametrisation {cfg.rotation!r}: expected axis_angle or 6d")
        self.trans = torch.nn.Parameter(torch.zeros(T - 1, 3, dtype=cfg.dtype))
        self.log_focal = torch.nn.Parameter(torch.zeros((), dtype=cfg.dtype), requires_grad=cfg.optimize_focal)
        self.log_depth = torch.nn.Parameter(torch.zeros(T - 1, dtype=cfg.dtype), requires_grad=cfg.optimize_depth_scale)

    def state(self) -> _State:
        i = self.init
        if self.cfg.rotation == "axis_angle":
            R_rest = axis_angle_to_matrix(self.rot) @ i.R[1:]
        else:
            R_rest = rotation_6d_to_matrix(self.rot)
        R = torch.cat([i.R[:1], R_rest])  # [T, 3, 3]
        t = torch.cat([i.t[:1], i.t[1:] + self.scene_scale * self.trans])  # [T, 3]
        log_s = torch.cat([i.log_s[:1], i.log_s[1:] + self.log_depth])  # [T]
        return _State(R, t, log_s, i.log_f + self.log_focal)


def _solve_adam(init: _State, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig, scale: float, progress: bool) -> tuple[_State, list[float]]:
    """Adam on the robust objective, then (optionally) L-BFGS with a strong-Wolfe line search."""
    model = _Model(init, scale, cfg)
    n = max(pairs.num, 1)

    def objective() -> torch.Tensor:
        st = model.state()
        total = 0.0
        for a in range(0, pairs.num, cfg.chunk):
            r, front = _residuals(st, pairs.chunk(a, a + cfg.chunk), K0, cfg)
            total = total + _cost(r, front, cfg)
        return total / n

    groups = [{"params": [model.rot], "lr": cfg.lr_rot}, {"params": [model.trans], "lr": cfg.lr_trans}]
    if cfg.optimize_focal:
        groups.append({"params": [model.log_focal], "lr": cfg.lr_scale})
    if cfg.optimize_depth_scale:
        groups.append({"params": [model.log_depth], "lr": cfg.lr_scale})
    history: list[float] = []
    if cfg.adam_iters > 0:
        adam = torch.optim.Adam(groups)
        best, stall = float("inf"), 0
        bar = tqdm(range(cfg.adam_iters), desc="poses (adam)", disable=not progress)
        for it in bar:
            adam.zero_grad(set_to_none=True)
            loss = objective()
            loss.backward()
            adam.step()
            val = float(loss.detach())
            history.append(val)
            if it % 20 == 0:
                bar.set_postfix(loss=f"{val:.4g}")
            best, stall = (val, 0) if val < best * (1 - 1e-5) else (best, stall + 1)
            if stall >= 40:
                break
        bar.close()
    if cfg.lbfgs_iters > 0:
        params = [p for g in groups for p in g["params"]]
        lbfgs = torch.optim.LBFGS(params, lr=1.0, max_iter=cfg.lbfgs_iters, history_size=20,
                                  line_search_fn="strong_wolfe", tolerance_grad=1e-12, tolerance_change=1e-14)
        bar = tqdm(total=cfg.lbfgs_iters, desc="poses (lbfgs)", disable=not progress)

        def closure() -> torch.Tensor:
            lbfgs.zero_grad(set_to_none=True)
            loss = objective()
            loss.backward()
            history.append(float(loss.detach()))
            bar.update(1)
            return loss

        lbfgs.step(closure)
        bar.close()
    with torch.no_grad():
        st = model.state()
    return _State(st.R.detach(), st.t.detach(), st.log_s.detach(), st.log_f.detach()), history


def optimize_poses(obs: Observations, K: torch.Tensor, cfg: PoseConfig | None = None, progress: bool = True) -> PoseResult:
    """Optimise camera-to-world poses for ``obs`` with intrinsics ``K [T, 4]`` (pixels)."""
    cfg = cfg or PoseConfig()
    T = obs.num_frames
    if T < 2:
        raise ValueError(f"pose estimation needs at least 2 frames, got {T}")
    t0 = time.perf_counter()
    K0 = K.to(cfg.dtype).expand(T, 4).contiguous()
    obs = Observations(obs.frame, obs.uv.to(cfg.dtype), obs.z.to(cfg.dtype), obs.valid, T)
    unseen = int((~obs.frames_observed()).sum())
    if unseen:
        log.warning("%d of %d frames have no valid observation; their poses only follow the initialisation", unseen, T)
    if cfg.init == "procrustes":
        init, fallback = init_poses(obs, K0)
        if fallback:
            log.warning("initialisation: %d frames had too few matches with the previous frame", fallback)
    elif cfg.init == "identity":
        init = torch.eye(4, dtype=cfg.dtype).expand(T, 4, 4).clone()
    else:
        raise ValueError(f"unknown init {cfg.init!r}: expected procrustes or identity")
    scene_scale = float(obs.z[obs.valid].median())
    pairs = Pairs.from_obs(obs)
    state = _State(init[:, :3, :3].clone(), init[:, :3, 3].clone(), torch.zeros(T, dtype=cfg.dtype), torch.zeros((), dtype=cfg.dtype))
    loss_init = _total_cost(state, pairs, K0, cfg)
    if cfg.solver == "lm":
        state, history = _solve_lm(state, pairs, K0, cfg, scene_scale, progress)
    elif cfg.solver == "adam":
        state, history = _solve_adam(state, pairs, K0, cfg, scene_scale, progress)
    else:
        raise ValueError(f"unknown solver {cfg.solver!r}: expected lm or adam")
    with torch.no_grad():
        loss_final = _total_cost(state, pairs, K0, cfg)
        pix = []
        for a in range(0, pairs.num, cfg.chunk):
            r, front = _residuals(state, pairs.chunk(a, a + cfg.chunk), K0, cfg)
            pix.append(torch.where(front, r[:, :2].norm(dim=-1), torch.full_like(r[:, 0], float("inf"))))
        err = torch.cat(pix) if pix else torch.zeros(0, dtype=cfg.dtype)
    c2w = make_pose(state.R, state.t)  # [T, 4, 4]
    stats = {
        "frames": T,
        "rows": obs.num_rows,
        "observations": int(obs.valid.sum()),
        "pairs": pairs.num,
        "unobserved_frames": unseen,
        "iterations": max(len(history) - 1, 0),
        "loss_init": loss_init,
        "loss_final": loss_final,
        "reproj_median_px": float(err.median()) if err.numel() else float("nan"),
        "reproj_mean_px": float(err[torch.isfinite(err)].mean()) if err.numel() else float("nan"),
        "inliers_2px": float((err < 2.0).double().mean()) if err.numel() else float("nan"),
        "focal_scale": float(torch.exp(state.log_f)),
        "seconds": time.perf_counter() - t0,
        "config": {k: (str(v) if isinstance(v, torch.dtype) else v) for k, v in asdict(cfg).items()},
    }
    log.info("poses: loss %.4g -> %.4g in %d iterations, median reprojection %.3f px (%.1f s)", loss_init, loss_final,
             stats["iterations"], stats["reproj_median_px"], stats["seconds"])
    K_out = focal_scale_intrinsics(K0, torch.exp(state.log_f))
    return PoseResult(c2w, K_out, torch.exp(state.log_s), init, stats)
