"""First-order solver: Adam on the robust objective, then (optionally) L-BFGS with a strong-Wolfe search."""

from __future__ import annotations

import torch
from tqdm.auto import tqdm

from .objective import PoseConfig, PoseState, pair_cost, state_residuals
from .residuals import Pairs
from .rotations import axis_angle_to_matrix, matrix_to_rotation_6d, rotation_6d_to_matrix

__all__ = ["solve_adam"]


class _Model(torch.nn.Module):
    """Adam/L-BFGS parameters around an initial state; frame 0 stays the identity."""

    def __init__(self, init: PoseState, scene_scale: float, cfg: PoseConfig):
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

    def state(self) -> PoseState:
        i = self.init
        if self.cfg.rotation == "axis_angle":
            R_rest = axis_angle_to_matrix(self.rot) @ i.R[1:]
        else:
            R_rest = rotation_6d_to_matrix(self.rot)
        R = torch.cat([i.R[:1], R_rest])  # [T, 3, 3]
        t = torch.cat([i.t[:1], i.t[1:] + self.scene_scale * self.trans])  # [T, 3]
        log_s = torch.cat([i.log_s[:1], i.log_s[1:] + self.log_depth])  # [T]
        return PoseState(R, t, log_s, i.log_f + self.log_focal)


def solve_adam(init: PoseState, pairs: Pairs, K0: torch.Tensor, cfg: PoseConfig, scale: float, progress: bool) -> tuple[PoseState, list[float]]:
    """Adam on the robust objective, then (optionally) L-BFGS with a strong-Wolfe line search."""
    model = _Model(init, scale, cfg)
    n = max(pairs.num, 1)

    def objective() -> torch.Tensor:
        st = model.state()
        total = 0.0
        for a in range(0, pairs.num, cfg.chunk):
            r, front = state_residuals(st, pairs.chunk(a, a + cfg.chunk), K0, cfg)
            total = total + pair_cost(r, front, cfg)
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
    return PoseState(st.R.detach(), st.t.detach(), st.log_s.detach(), st.log_f.detach()), history
