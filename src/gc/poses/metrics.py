"""Trajectory accuracy: ATE after a similarity (Umeyama sim3) alignment, relative rotation errors.

Poses are camera-to-world ``[T, 4, 4]``. Estimated trajectories are up to a similarity (gauge: first
frame, scale from the point maps), so the ATE aligns camera centres with a sim3 first.
"""

from __future__ import annotations

import numpy as np
import roma
import torch

__all__ = ["align_sim3", "rotation_angle_deg", "trajectory_errors"]


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def rotation_angle_deg(R: torch.Tensor) -> torch.Tensor:
    """Rotation angle in degrees ``[...]`` of ``R [..., 3, 3]`` (via unit quaternions: robust near 0 and 180)."""
    return torch.rad2deg(roma.rotmat_to_rotvec(R).norm(dim=-1))


def _spread(centres: torch.Tensor) -> float:
    """Largest distance of camera centres ``[T, 3]`` from their mean (0: the trajectory does not translate)."""
    return float((centres - centres.mean(0)).norm(dim=-1).max())


def align_sim3(est_c2w, gt_c2w) -> tuple[float, torch.Tensor, torch.Tensor]:
    """``(s, R, t)`` mapping estimated camera centres onto ground truth: ``gt ~ s R est + t``.

    ``est_c2w``, ``gt_c2w``: camera-to-world ``[T, 4, 4]``. When either trajectory does not translate (a pure
    rotation), the centres fix no scale: ``s = 1`` (the estimate's units taken as the ground truth's) and
    ``R`` from frame 0's orientations, so spurious estimated translation still counts in the ATE.
    """
    est, gt = _t(est_c2w), _t(gt_c2w)
    ce, cg = est[:, :3, 3], gt[:, :3, 3]
    if min(_spread(ce), _spread(cg)) < 1e-12:  # no translation: rotation from frame 0
        R = gt[0, :3, :3] @ est[0, :3, :3].T
        return 1.0, R, cg.mean(0) - R @ ce.mean(0)
    R, t, s = roma.rigid_points_registration(ce, cg, compute_scaling=True)  # Umeyama sim3
    return float(s), R, t


def trajectory_errors(est_c2w, gt_c2w, delta: int = 1) -> dict[str, float]:
    """Headline errors of an estimated trajectory against ground truth.

    ``ate``: RMSE of camera centres after sim3 alignment (ground-truth units); ``ate_rel``: ``ate`` over the
    ground-truth path length; ``rre_deg``: mean angle of ``(R_gt_rel)^T R_est_rel`` for frame pairs
    ``delta`` apart (gauge free); ``rre_max_deg``; ``are_deg``/``are_max_deg``: rotation error of each frame
    relative to the first frame (``R_0^T R_t`` compared; the optimiser's gauge), so it includes drift;
    ``rte``: mean relative translation error (after the sim3 scale); ``scale``: the sim3 scale.
    """
    est, gt = _t(est_c2w), _t(gt_c2w)
    if est.shape != gt.shape or est.shape[-2:] != (4, 4):
        raise ValueError(f"trajectory_errors: expected two [T, 4, 4] trajectories, got {tuple(est.shape)} and {tuple(gt.shape)}")
    s, R, t = align_sim3(est, gt)
    ce = (s * (R @ est[:, :3, 3].T)).T + t
    cg = gt[:, :3, 3]
    ate = float(((ce - cg) ** 2).sum(-1).mean().sqrt())
    path = float((cg[1:] - cg[:-1]).norm(dim=-1).sum())
    re0 = est[:1, :3, :3].transpose(1, 2) @ est[:, :3, :3]  # [T, 3, 3] relative to frame 0
    rg0 = gt[:1, :3, :3].transpose(1, 2) @ gt[:, :3, :3]
    are = rotation_angle_deg(rg0.transpose(1, 2) @ re0)
    T = est.shape[0]
    d = min(delta, T - 1)
    rel_e = est[:-d, :3, :3].transpose(1, 2) @ est[d:, :3, :3]
    rel_g = gt[:-d, :3, :3].transpose(1, 2) @ gt[d:, :3, :3]
    rre = rotation_angle_deg(rel_g.transpose(1, 2) @ rel_e)
    te = s * (est[:-d, :3, :3].transpose(1, 2) @ (est[d:, :3, 3] - est[:-d, :3, 3])[..., None])[..., 0]
    tg = (gt[:-d, :3, :3].transpose(1, 2) @ (gt[d:, :3, 3] - gt[:-d, :3, 3])[..., None])[..., 0]
    return {
        "ate": ate,
        "ate_rel": ate / path if path > 0 else float("nan"),
        "rre_deg": float(rre.mean()),
        "rre_max_deg": float(rre.max()),
        "are_deg": float(are.mean()),
        "are_max_deg": float(are.max()),
        "rte": float((te - tg).norm(dim=-1).mean()),
        "scale": s,
    }
