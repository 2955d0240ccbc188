"""Camera poses from windowed correspondences and predicted depth (the supplement's objective).

Minimises ``sum rho(|r_ij|^2)`` over all ordered pairs of slots of every track row (see ``residuals``)
over per-frame camera-to-world rotations and translations, optionally one shared focal scale and one
depth scale per frame. Gauge: frame 0 is the identity (and keeps depth scale 1); the metric scale is the
point maps'. Solver: Levenberg-Marquardt on IRLS-weighted normal equations in torch (about 5-15
iterations; see ``lm``). Initialisation chains closed-form Procrustes fits (``roma``'s Kabsch/Umeyama) of
consecutive frames' lifted 3D correspondences.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import roma
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .intrinsics import focal_scale_intrinsics
from .lm import solve_lm
from .objective import PoseConfig, PoseState, pair_cost, state_residuals, total_cost
from .observations import Observations
from .residuals import Pairs, lift

__all__ = ["PoseConfig", "PoseResult", "init_poses", "optimize_poses"]

log = logging.getLogger(__name__)


@dataclass
class PoseResult:
    """``c2w [T, 4, 4]``, ``K [T, 4]`` (after any focal scale), ``depth_scale [T]``, ``init_c2w``, stats."""

    c2w: torch.Tensor
    K: torch.Tensor
    depth_scale: torch.Tensor
    init_c2w: torch.Tensor
    stats: dict = field(default_factory=dict)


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
                R, tr = roma.rigid_points_registration(src, dst, weights=w)  # dst ~ R src + tr
                res = (src @ R.T + tr - dst).norm(dim=-1)
                w = (res <= 3.0 * res[w > 0].median() + 1e-12).to(dt)
                if int(w.sum()) < min_matches:
                    break
            rel = roma.Rigid(R, tr).to_homogeneous()  # [4, 4]
        c2w.append(c2w[-1] @ rel)
        rel_prev = rel
    return torch.stack(c2w), fallback  # [T, 4, 4]


def _ranges(frames) -> str:
    """Frame indices as text: ``[0, 1, 2, 5]`` -> ``"frames 0-2, 5"``, ``[4]`` -> ``"frame 4"``."""
    out, frames = [], list(frames)
    for k, f in enumerate(frames):
        if k == 0 or f != frames[k - 1] + 1:
            out.append([f, f])
        else:
            out[-1][1] = f
    return ("frame " if len(frames) == 1 else "frames ") + ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in out)


def _linked_frames(pairs: Pairs, T: int, ref: int) -> torch.Tensor:
    """Bool ``[T]``: frames joined to frame ``ref`` by a chain of constrained pairs (shared track rows)."""
    g = coo_matrix((np.ones(pairs.num), (pairs.fi.numpy(), pairs.fj.numpy())), shape=(T, T))
    label = connected_components(g, directed=False)[1]
    return torch.from_numpy(label == label[ref])


def optimize_poses(obs: Observations, K: torch.Tensor, cfg: PoseConfig | None = None, progress: bool = True) -> PoseResult:
    """Optimise camera-to-world poses ``[T, 4, 4]`` for ``obs`` with intrinsics ``K [T, 4]`` (pixels).

    Gauge: the world is camera 0, or, when the first frames have no observation (all-invalid point maps),
    the first observed camera; the frames before it repeat its pose (identity). Frames not linked to it by
    any chain of shared tracks keep their initial guess; both cases are logged as warnings naming the frames.
    """
    cfg = cfg or PoseConfig()
    T = obs.num_frames
    if T < 2:
        raise ValueError(f"pose estimation needs at least 2 frames, got {T}")
    t0 = time.perf_counter()
    K0 = K.to(cfg.dtype).expand(T, 4).contiguous()
    obs = Observations(obs.frame, obs.uv.to(cfg.dtype), obs.z.to(cfg.dtype), obs.valid, T)
    seen = obs.frames_observed()
    unseen = int((~seen).sum())
    ref = int(seen.to(torch.uint8).argmax())  # the first observed frame is the world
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
    lost = ~_linked_frames(pairs, T, ref)
    lost[:ref] = False
    if ref:
        log.warning("%s: no tracked point with valid depth; the world is camera %d, and they repeat its pose",
                    _ranges(range(ref)), ref)
    if lost.any():
        log.warning("%s: no track with valid depth links them to camera %d (directly or through other frames); "
                    "their poses only follow the initialisation, a guess", _ranges(lost.nonzero()[:, 0].tolist()), ref)
    state = PoseState(init[:, :3, :3].clone(), init[:, :3, 3].clone(), torch.zeros(T, dtype=cfg.dtype), torch.zeros((), dtype=cfg.dtype))
    loss_init = total_cost(state, pairs, K0, cfg)
    state, history = solve_lm(state, pairs, K0, cfg, scene_scale, progress, cost=loss_init)
    with torch.no_grad():  # one residual pass: the final cost (as total_cost sums it) and the pixel errors
        cost, pix = 0.0, []
        for a in range(0, pairs.num, cfg.chunk):
            r, front = state_residuals(state, pairs.chunk(a, a + cfg.chunk), K0, cfg)
            cost += float(pair_cost(r, front, cfg))
            pix.append(torch.where(front, r[:, :2].norm(dim=-1), torch.full_like(r[:, 0], float("inf"))))
        loss_final = cost / max(pairs.num, 1)
        err = torch.cat(pix) if pix else torch.zeros(0, dtype=cfg.dtype)
    c2w = roma.Rigid(state.R, state.t).to_homogeneous()  # [T, 4, 4]
    depth_scale = torch.exp(state.log_s)
    if ref:  # re-anchor on the first observed camera (its pose and depth scale are free when frame 0 joins no pair)
        c2w = torch.linalg.solve(c2w[ref], c2w)
        c2w[:, :3, 3] /= depth_scale[ref]
        depth_scale = depth_scale / depth_scale[ref]
        c2w[:ref], depth_scale[:ref] = torch.eye(4, dtype=c2w.dtype), 1.0
    stats = {
        "frames": T,
        "rows": obs.num_rows,
        "observations": int(obs.valid.sum()),
        "pairs": pairs.num,
        "unobserved_frames": unseen,
        "unlinked_frames": int(lost.sum()),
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
    return PoseResult(c2w, K_out, depth_scale, init, stats)
