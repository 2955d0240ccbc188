"""Camera poses from windowed correspondences and predicted depth (the supplement's objective).

Each observation of row ``m`` at slot ``i`` is lifted with its depth and the intrinsics of its frame,
moved to the world with that frame's camera-to-world pose, and re-projected into every other slot ``j``
of the row: the residual is ``[u, v]`` in pixels plus ``depth_weight * f * (z_proj - z_j) / z_j``
(the paper compares ``[p_j, D(p_j)]``), under a robust loss. Gauge: frame 0 is the identity; the scale
comes from the point maps. Adam first, then L-BFGS.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field

import torch
from tqdm.auto import tqdm

from .intrinsics import focal_scale_intrinsics
from .observations import Observations
from .rotations import (
    axis_angle_to_matrix,
    make_pose,
    matrix_to_rotation_6d,
    rotation_6d_to_matrix,
    umeyama,
)

__all__ = ["PoseConfig", "PoseResult", "lift", "init_poses", "optimize_poses", "robust_loss"]

log = logging.getLogger(__name__)


@dataclass
class PoseConfig:
    """Optimisation settings; learning rates are per parameter group (radians, median-depth units)."""

    rotation: str = "axis_angle"  # "axis_angle" (increment on the initial rotation) or "6d"
    loss: str = "huber"  # "huber", "cauchy" or "l2"
    delta: float = 1.0  # robust-loss scale (pixels)
    depth_weight: float = 0.5  # weight of the relative-depth residual (in focal-length pixels)
    init: str = "procrustes"  # "procrustes" (chained consecutive-frame fits) or "identity"
    adam_iters: int = 300
    lr_rot: float = 2e-3
    lr_trans: float = 2e-3  # translation step in units of the median depth
    lr_scale: float = 1e-3  # log focal / log depth scale steps
    lbfgs_iters: int = 100  # 0 disables the L-BFGS refinement
    optimize_focal: bool = False  # one shared focal scale on all frames' fx, fy
    optimize_depth_scale: bool = False  # one depth scale per frame (frame 0 fixed), absorbs flicker
    dtype: torch.dtype = torch.float64


@dataclass
class PoseResult:
    """``c2w [T, 4, 4]``, ``K [T, 4]`` (after any focal scale), ``depth_scale [T]``, ``init_c2w``, stats."""

    c2w: torch.Tensor
    K: torch.Tensor
    depth_scale: torch.Tensor
    init_c2w: torch.Tensor
    stats: dict = field(default_factory=dict)


def robust_loss(r2: torch.Tensor, kind: str, delta: float) -> torch.Tensor:
    """Robust penalty of squared residual norms ``r2`` (Huber, Cauchy or plain ``r2 / 2``)."""
    if kind == "l2":
        return 0.5 * r2
    d2 = delta * delta
    if kind == "huber":
        big = r2 > d2
        r = torch.sqrt(torch.where(big, r2, torch.full_like(r2, d2)))
        return torch.where(big, delta * (r - 0.5 * delta), 0.5 * r2)
    if kind == "cauchy":
        return 0.5 * d2 * torch.log1p(r2 / d2)
    raise ValueError(f"unknown robust loss {kind!r}: expected huber, cauchy or l2")


def lift(uv: torch.Tensor, z: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project pixels ``uv [..., 2]`` at depth ``z [...]`` with ``K [..., 4]`` -> ``[..., 3]``."""
    fx, fy, cx, cy = K.unbind(-1)
    return torch.stack([(uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z], -1)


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
                med = res[w > 0].median() if (w > 0).any() else res.median()
                w = (res <= 3.0 * med + 1e-9).to(dt)
                if int(w.sum()) < min_matches:
                    break
            rel = make_pose(R, tr)
        c2w.append(c2w[-1] @ rel)
        rel_prev = rel
    return torch.stack(c2w), fallback  # [T, 4, 4]


class _Model(torch.nn.Module):
    """Per-frame pose parameters around an initial guess; frame 0 stays the identity."""

    def __init__(self, init_c2w: torch.Tensor, scene_scale: float, cfg: PoseConfig):
        super().__init__()
        T = init_c2w.shape[0]
        self.cfg, self.scene_scale = cfg, scene_scale
        self.register_buffer("R0", init_c2w[:, :3, :3].clone())
        self.register_buffer("t0", init_c2w[:, :3, 3].clone())
        if cfg.rotation == "axis_angle":
            self.rot = torch.nn.Parameter(torch.zeros(T - 1, 3, dtype=init_c2w.dtype))
        elif cfg.rotation == "6d":
            self.rot = torch.nn.Parameter(matrix_to_rotation_6d(init_c2w[1:, :3, :3]).clone())
        else:
            raise ValueError(f"unknown rotation parametrisation {cfg.rotation!r}: expected axis_angle or 6d")
        self.trans = torch.nn.Parameter(torch.zeros(T - 1, 3, dtype=init_c2w.dtype))
        self.log_focal = torch.nn.Parameter(torch.zeros((), dtype=init_c2w.dtype), requires_grad=cfg.optimize_focal)
        self.log_depth = torch.nn.Parameter(torch.zeros(T - 1, dtype=init_c2w.dtype), requires_grad=cfg.optimize_depth_scale)

    def poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera-to-world ``R [T, 3, 3]`` and ``t [T, 3]``."""
        if self.cfg.rotation == "axis_angle":
            R_rest = axis_angle_to_matrix(self.rot) @ self.R0[1:]
        else:
            R_rest = rotation_6d_to_matrix(self.rot)
        R = torch.cat([self.R0[:1], R_rest])  # [T, 3, 3]
        t = torch.cat([self.t0[:1], self.t0[1:] + self.scene_scale * self.trans])  # [T, 3]
        return R, t

    def depth_scale(self) -> torch.Tensor:
        return torch.exp(torch.cat([torch.zeros_like(self.log_depth[:1]), self.log_depth]))  # [T]


@dataclass
class _Pairs:
    """Flat list of the ``P`` constrained pairs: source slot ``(row, i)`` lifted, projected into slot ``j``."""

    src: torch.Tensor  # [P] flat index into the [M * L] slots
    dst: torch.Tensor  # [P]

    @staticmethod
    def from_obs(obs: Observations) -> _Pairs:
        M, L = obs.valid.shape
        off = ~torch.eye(L, dtype=torch.bool)
        m, i, j = torch.nonzero(obs.valid[:, :, None] & obs.valid[:, None, :] & off, as_tuple=True)
        return _Pairs(m * L + i, m * L + j)


def _residuals(model: _Model, obs: Observations, pairs: _Pairs, K0: torch.Tensor, depth_weight: float):
    """Squared residual norms ``[P]`` (pixels, plus the weighted relative depth) and the pixel part ``[P]``."""
    R, t = model.poses()  # [T, 3, 3], [T, 3] camera-to-world
    K = focal_scale_intrinsics(K0, torch.exp(model.log_focal))  # [T, 4]
    s = model.depth_scale()  # [T]
    f = obs.frame.reshape(-1)  # [M*L]
    sel = torch.index_select  # gathers whose backward is a cheap index_add
    z = obs.z.reshape(-1) * sel(s, 0, f)  # [M*L]
    uv = obs.uv.reshape(-1, 2)  # [M*L, 2]
    Xw = (sel(R, 0, f) * lift(uv, z, sel(K, 0, f))[:, None, :]).sum(-1) + sel(t, 0, f)  # [M*L, 3] world points
    fj = sel(f, 0, pairs.dst)  # [P] frame of the target slot
    d = sel(Xw, 0, pairs.src) - sel(t, 0, fj)  # [P, 3]
    Xj = (sel(R, 0, fj) * d[:, :, None]).sum(-2)  # [P, 3] = R_j^T (Xw_i - t_j)
    Kj = sel(K, 0, fj)  # [P, 4]
    zj = Xj[:, 2]
    zsafe = torch.where(zj > 1e-9, zj, torch.ones_like(zj))
    uvj = sel(uv, 0, pairs.dst)
    du = Kj[:, 0] * Xj[:, 0] / zsafe + Kj[:, 2] - uvj[:, 0]
    dv = Kj[:, 1] * Xj[:, 1] / zsafe + Kj[:, 3] - uvj[:, 1]
    zobs = sel(z, 0, pairs.dst).clamp_min(1e-9)
    dz = (depth_weight * 0.5) * (Kj[:, 0] + Kj[:, 1]) * (zj - zobs) / zobs
    pix2 = du * du + dv * dv
    r2 = pix2 + dz * dz
    behind = zj <= 1e-9  # a point behind camera j: a large constant penalty, no gradient through it
    return torch.where(behind, torch.full_like(r2, 1e6), r2), pix2


def optimize_poses(
    obs: Observations, K: torch.Tensor, cfg: PoseConfig | None = None, progress: bool = True
) -> PoseResult:
    """Optimise camera-to-world poses for ``obs`` with intrinsics ``K [T, 4]`` (pixels)."""
    cfg = cfg or PoseConfig()
    T = obs.num_frames
    if T < 2:
        raise ValueError(f"pose estimation needs at least 2 frames, got {T}")
    t0 = time.perf_counter()
    K0 = K.to(cfg.dtype)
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
    model = _Model(init, scene_scale, cfg)
    pairs = _Pairs.from_obs(obs)
    n_pairs = max(1, int(pairs.src.numel()))

    def objective() -> torch.Tensor:
        r2, _ = _residuals(model, obs, pairs, K0, cfg.depth_weight)
        return robust_loss(r2, cfg.loss, cfg.delta).sum() / n_pairs

    with torch.no_grad():
        loss_init = float(objective())
    groups = [{"params": [model.rot], "lr": cfg.lr_rot}, {"params": [model.trans], "lr": cfg.lr_trans}]
    if cfg.optimize_focal:
        groups.append({"params": [model.log_focal], "lr": cfg.lr_scale})
    if cfg.optimize_depth_scale:
        groups.append({"params": [model.log_depth], "lr": cfg.lr_scale})
    trainable = [p for g in groups for p in g["params"]]
    history = [loss_init]
    if cfg.adam_iters > 0:
        adam = torch.optim.Adam(groups)
        bar = tqdm(range(cfg.adam_iters), desc="poses (adam)", disable=not progress)
        best, stall = math.inf, 0
        for it in bar:
            adam.zero_grad(set_to_none=True)
            loss = objective()
            loss.backward()
            adam.step()
            val = float(loss.detach())
            history.append(val)
            if it % 20 == 0:
                bar.set_postfix(loss=f"{val:.4g}")
            if val < best * (1 - 1e-4):
                best, stall = val, 0
            else:
                stall += 1
                if stall >= 40:
                    break
        bar.close()
    if cfg.lbfgs_iters > 0:
        lbfgs = torch.optim.LBFGS(
            trainable, lr=1.0, max_iter=cfg.lbfgs_iters, history_size=20, line_search_fn="strong_wolfe",
            tolerance_grad=1e-12, tolerance_change=1e-14,
        )
        bar = tqdm(total=cfg.lbfgs_iters, desc="poses (lbfgs)", disable=not progress)

        def closure() -> torch.Tensor:
            lbfgs.zero_grad(set_to_none=True)
            loss = objective()
            loss.backward()
            bar.update(1)
            return loss

        lbfgs.step(closure)
        bar.close()
    with torch.no_grad():
        r2, pix2 = _residuals(model, obs, pairs, K0, cfg.depth_weight)
        loss_final = float(robust_loss(r2, cfg.loss, cfg.delta).sum() / n_pairs)
        R, t = model.poses()
        c2w = make_pose(R, t)  # [T, 4, 4]
        Kf = focal_scale_intrinsics(K0, torch.exp(model.log_focal))
        err = torch.sqrt(pix2)
        stats = {
            "frames": T,
            "rows": obs.num_rows,
            "observations": int(obs.valid.sum()),
            "pairs": n_pairs,
            "unobserved_frames": unseen,
            "loss_init": loss_init,
            "loss_final": loss_final,
            "reproj_median_px": float(err.median()) if err.numel() else float("nan"),
            "reproj_mean_px": float(err.mean()) if err.numel() else float("nan"),
            "inliers_2px": float((err < 2.0).double().mean()) if err.numel() else float("nan"),
            "focal_scale": float(torch.exp(model.log_focal)),
            "seconds": time.perf_counter() - t0,
            "config": {k: (str(v) if isinstance(v, torch.dtype) else v) for k, v in asdict(cfg).items()},
        }
    log.info("poses: loss %.4g -> %.4g, median reprojection %.3f px (%.1f s)", loss_init, loss_final,
             stats["reproj_median_px"], stats["seconds"])
    return PoseResult(c2w.detach(), Kf.detach(), model.depth_scale().detach(), init, stats)
