"""Cross-frame residuals of windowed observations and the robust penalties applied to them.

For a pair (slot ``i`` lifted, slot ``j`` observed) of one track row: the point of slot ``i`` is lifted
with its depth (times its frame's depth scale) and intrinsics, moved to the world by camera ``i``'s
camera-to-world pose and projected into camera ``j``. The residual is ``[du, dv, dz]``: pixel offsets
and ``depth_weight * f * (z_proj - z_j) / z_j`` (the supplement compares ``[p_j, D(p_j)]``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from .observations import Observations

__all__ = ["Pairs", "lift", "pair_residuals", "robust_loss", "robust_weight"]


def lift(uv: torch.Tensor, z: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project pixels ``uv [..., 2]`` at depth ``z [...]`` with ``K [..., 4]`` -> ``[..., 3]``."""
    fx, fy, cx, cy = K.unbind(-1)
    return torch.stack([(uv[..., 0] - cx) / fx * z, (uv[..., 1] - cy) / fy * z, z], -1)


@dataclass
class Pairs:
    """The ``P`` constrained pairs of an ``Observations``: flat slot indices and their frames and data."""

    src: torch.Tensor  # [P] flat index into the M * L slots (lifted)
    dst: torch.Tensor  # [P] (observed)
    fi: torch.Tensor  # [P] frame of src
    fj: torch.Tensor  # [P] frame of dst
    uv_i: torch.Tensor  # [P, 2]
    z_i: torch.Tensor  # [P]
    uv_j: torch.Tensor  # [P, 2]
    z_j: torch.Tensor  # [P]

    @staticmethod
    def from_obs(obs: Observations) -> Pairs:
        M, L = obs.valid.shape
        off = ~torch.eye(L, dtype=torch.bool)
        m, i, j = torch.nonzero(obs.valid[:, :, None] & obs.valid[:, None, :] & off, as_tuple=True)
        src, dst = m * L + i, m * L + j
        f, uv, z = obs.frame.reshape(-1), obs.uv.reshape(-1, 2), obs.z.reshape(-1)
        return Pairs(src, dst, f[src], f[dst], uv[src], z[src], uv[dst], z[dst])

    @property
    def num(self) -> int:
        return int(self.src.numel())

    def select(self, index) -> Pairs:
        """The pairs at ``index`` (a slice, or an index tensor) of every field."""
        return Pairs(*(getattr(self, f.name)[index] for f in fields(self)))

    def chunk(self, start: int, stop: int) -> Pairs:
        return self.select(slice(start, stop))


def _apply_rot(R: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R [P, 3, 3] @ v [P, 3]`` element-wise (tiny batched matmuls are slow on CPU)."""
    return (R * v[:, None, :]).sum(-1)


def _apply_rot_t(R: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R^T @ v`` for ``R [P, 3, 3]``, ``v [P, 3]``."""
    return (R * v[:, :, None]).sum(-2)


def pair_residuals(
    R_i: torch.Tensor,
    t_i: torch.Tensor,
    R_j: torch.Tensor,
    t_j: torch.Tensor,
    s_i: torch.Tensor,
    s_j: torch.Tensor,
    K_i: torch.Tensor,
    K_j: torch.Tensor,
    pairs: Pairs,
    depth_weight: float,
    w_i: torch.Tensor | None = None,
    w_j: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Residuals ``[P, 3]`` (``du, dv`` pixels, weighted relative depth) and a ``[P]`` in-front mask.

    ``R_* [P, 3, 3]``, ``t_* [P, 3]``: camera-to-world poses of each pair's two frames; ``s_* [P]`` depth
    scales; ``K_* [P, 4]`` intrinsics. ``w_* [P, 3]``: world-frame rotation-vector increments that
    left-multiply ``R_*``, taken to first order (``exp([w]x) X ~ X + w x X``): the residuals and their
    Jacobians are exact at ``w = 0``, where the Levenberg-Marquardt solver evaluates them; steps are then
    applied with ``roma.rotvec_to_rotmat``.
    """
    Xw = _apply_rot(R_i, lift(pairs.uv_i, pairs.z_i * s_i, K_i))  # [P, 3]
    if w_i is not None:
        Xw = Xw + torch.cross(w_i, Xw, dim=-1)  # [P, 3]
    d = Xw + t_i - t_j  # [P, 3] world offset from camera j
    if w_j is not None:
        d = d - torch.cross(w_j, d, dim=-1)  # rotation by -w_j
    Xj = _apply_rot_t(R_j, d)  # [P, 3] in camera j
    zj = Xj[:, 2]
    front = zj > 1e-9
    zs = torch.where(front, zj, torch.ones_like(zj))
    du = K_j[:, 0] * Xj[:, 0] / zs + K_j[:, 2] - pairs.uv_j[:, 0]
    dv = K_j[:, 1] * Xj[:, 1] / zs + K_j[:, 3] - pairs.uv_j[:, 1]
    zo = (pairs.z_j * s_j).clamp_min(1e-12)
    dz = (0.5 * depth_weight) * (K_j[:, 0] + K_j[:, 1]) * (zj - zo) / zo
    return torch.stack([du, dv, dz], -1), front  # [P, 3], [P]


BEHIND_PENALTY = 1e6  # squared residual charged for a point behind the target camera


def robust_loss(r2: torch.Tensor, kind: str, delta: float) -> torch.Tensor:
    """Robust penalty of squared residual norms ``r2`` (Huber, Cauchy, or plain ``r2 / 2``)."""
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


def robust_weight(r2: torch.Tensor, kind: str, delta: float) -> torch.Tensor:
    """IRLS weights ``2 * d rho / d r2``: minimising ``sum w r2 / 2`` matches the robust gradient."""
    if kind == "l2":
        return torch.ones_like(r2)
    d2 = delta * delta
    if kind == "huber":
        return torch.where(r2 > d2, delta / torch.sqrt(r2.clamp_min(d2)), torch.ones_like(r2))
    if kind == "cauchy":
        return 1.0 / (1.0 + r2 / d2)
    raise ValueError(f"unknown robust loss {kind!r}: expected huber, cauchy or l2")
