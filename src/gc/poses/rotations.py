"""Rotations and rigid transforms in torch: axis-angle, 6D, quaternions, Procrustes/Umeyama.

Poses are 4x4 matrices. ``c2w`` maps camera coordinates (OpenCV: x right, y down, z forward) to world
coordinates; ``w2c = inverse(c2w)``. Quaternions are ``(qw, qx, qy, qz)`` (COLMAP's order), unit norm.
"""

from __future__ import annotations

import torch

__all__ = [
    "axis_angle_to_matrix",
    "rotate_axis_angle",
    "matrix_to_axis_angle",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "make_pose",
    "invert_pose",
    "rotation_angle_deg",
    "umeyama",
]


def _skew(v: torch.Tensor) -> torch.Tensor:
    """``v [..., 3]`` -> cross-product matrices ``[..., 3, 3]``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(*v.shape[:-1], 3, 3)


def _rodrigues_coeffs(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(theta^2, sin(theta)/theta, (1 - cos(theta))/theta^2)`` of ``w [..., 3]``, each ``[..., 1]``.

    Taylor expansions below ~1e-4 rad keep the values and gradients finite at ``w = 0``.
    """
    theta2 = (w * w).sum(-1, keepdim=True)
    small = theta2 < 1e-8
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe2)
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    return theta2, a, b


def axis_angle_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: axis-angle ``w [..., 3]`` (radians) -> rotation matrices ``[..., 3, 3]``.

    ``R = I + a [w]x + b (w w^T - theta^2 I)``, written element-wise (no batched matmuls).
    """
    theta2, a, b = _rodrigues_coeffs(w)
    a, b, theta2 = a[..., None], b[..., None], theta2[..., None]  # [..., 1, 1]
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + a * _skew(w) + b * (w[..., :, None] * w[..., None, :] - theta2 * eye)


def rotate_axis_angle(w: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v [..., 3]`` by axis-angle ``w [..., 3]``: ``v + a w x v + b w x (w x v)``."""
    _, a, b = _rodrigues_coeffs(w)
    wv = torch.cross(w, v, dim=-1)
    return v + a * wv + b * torch.cross(w, wv, dim=-1)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` -> axis-angle ``[..., 3]`` (via quaternions, stable near pi)."""
    q = matrix_to_quaternion(R)  # [..., 4]
    q = torch.where(q[..., :1] < 0, -q, q)
    vec = q[..., 1:]
    s = vec.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    scale = torch.where(s > 1e-12, angle / s.clamp_min(1e-12), 2.0 * torch.ones_like(s))
    return vec * scale


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Zhou et al. 6D ``[..., 6]`` (first two columns) -> rotation ``[..., 3, 3]`` by Gram-Schmidt."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)  # columns [..., 3, 3]


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """Rotation ``[..., 3, 3]`` -> 6D ``[..., 6]`` (its first two columns)."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` -> unit quaternions ``(qw, qx, qy, qz)`` ``[..., 4]``, ``qw >= 0``.

    Shepperd's method: picks the numerically largest of the four candidate solutions per matrix.
    """
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    cand = torch.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        -1,
    )  # [..., 4] = 4 * q_i^2
    i = cand.argmax(-1)
    r = torch.sqrt(cand.clamp_min(1e-20))  # [..., 4] = 2 |q_i|
    w0 = torch.stack([r[..., 0] / 2, (m[..., 2, 1] - m[..., 1, 2]) / (2 * r[..., 0]),
                      (m[..., 0, 2] - m[..., 2, 0]) / (2 * r[..., 0]), (m[..., 1, 0] - m[..., 0, 1]) / (2 * r[..., 0])], -1)
    x0 = torch.stack([(m[..., 2, 1] - m[..., 1, 2]) / (2 * r[..., 1]), r[..., 1] / 2,
                      (m[..., 0, 1] + m[..., 1, 0]) / (2 * r[..., 1]), (m[..., 0, 2] + m[..., 2, 0]) / (2 * r[..., 1])], -1)
    y0 = torch.stack([(m[..., 0, 2] - m[..., 2, 0]) / (2 * r[..., 2]), (m[..., 0, 1] + m[..., 1, 0]) / (2 * r[..., 2]),
                      r[..., 2] / 2, (m[..., 1, 2] + m[..., 2, 1]) / (2 * r[..., 2])], -1)
    z0 = torch.stack([(m[..., 1, 0] - m[..., 0, 1]) / (2 * r[..., 3]), (m[..., 0, 2] + m[..., 2, 0]) / (2 * r[..., 3]),
                      (m[..., 1, 2] + m[..., 2, 1]) / (2 * r[..., 3]), r[..., 3] / 2], -1)
    allq = torch.stack([w0, x0, y0, z0], -2)  # [..., 4 candidates, 4]
    q = torch.gather(allq, -2, i[..., None, None].expand(*i.shape, 1, 4)).squeeze(-2)  # [..., 4]
    q = torch.nn.functional.normalize(q, dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternions ``(qw, qx, qy, qz)`` ``[..., 4]`` (normalised here) -> rotations ``[..., 3, 3]``."""
    w, x, y, z = torch.nn.functional.normalize(q, dim=-1).unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, -1).reshape(*q.shape[:-1], 3, 3)


def make_pose(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``R [..., 3, 3]``, ``t [..., 3]`` -> homogeneous ``[..., 4, 4]``."""
    top = torch.cat([R, t[..., None]], dim=-1)  # [..., 3, 4]
    bottom = torch.zeros(*R.shape[:-2], 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)  # [..., 4, 4]


def invert_pose(P: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid ``[..., 4, 4]`` transforms (``R^T``, ``-R^T t``)."""
    R, t = P[..., :3, :3], P[..., :3, 3]
    Rt = R.transpose(-1, -2)
    return make_pose(Rt, -(Rt @ t[..., None])[..., 0])


def rotation_angle_deg(R: torch.Tensor) -> torch.Tensor:
    """Rotation angle in degrees of ``[..., 3, 3]`` matrices (robust near 0 and 180 degrees)."""
    return torch.rad2deg(matrix_to_axis_angle(R).norm(dim=-1))


def umeyama(
    src: torch.Tensor, dst: torch.Tensor, weight: torch.Tensor | None = None, with_scale: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closed-form ``(s, R, t)`` minimising ``sum w ||s R src + t - dst||^2`` (Umeyama 1991).

    ``src``, ``dst``: ``[N, 3]``; ``weight [N]`` (non-negative) or None. ``with_scale=False`` is the
    Kabsch/Procrustes rigid fit (``s = 1``). Returns ``s`` (0-d), ``R [3, 3]`` (det +1), ``t [3]``.
    """
    if src.shape != dst.shape or src.ndim != 2 or src.shape[-1] != 3:
        raise ValueError(f"umeyama: expected matching [N, 3] point sets, got {tuple(src.shape)} and {tuple(dst.shape)}")
    w = torch.ones(src.shape[0], dtype=src.dtype, device=src.device) if weight is None else weight.to(src.dtype)
    w = w / w.sum().clamp_min(1e-30)
    mu_s = (w[:, None] * src).sum(0)
    mu_d = (w[:, None] * dst).sum(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = (w[:, None, None] * (xd[:, :, None] * xs[:, None, :])).sum(0)  # [3, 3] = E[d s^T]
    U, S, Vh = torch.linalg.svd(cov)
    D = torch.ones(3, dtype=src.dtype, device=src.device)
    if torch.det(U) * torch.det(Vh) < 0:
        D[2] = -1.0
    R = U @ torch.diag(D) @ Vh
    if with_scale:
        var_s = (w * (xs * xs).sum(-1)).sum()
        s = (S * D).sum() / var_s.clamp_min(1e-30)
    else:
        s = torch.ones((), dtype=src.dtype, device=src.device)
    t = mu_d - s * (R @ mu_s)
    return s, R, t
