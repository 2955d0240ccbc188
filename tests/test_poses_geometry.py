"""Pose maths: rotations (roma, as used), Umeyama, intrinsics fit, depth sampling, windows, robust losses, metrics."""

from __future__ import annotations

import numpy as np
import pytest
import roma
import torch

from gcrafter.geometry import depth_to_points
from gcrafter.poses.intrinsics import estimate_intrinsics
from gcrafter.poses.metrics import rotation_angle_deg, trajectory_errors
from gcrafter.poses.observations import sample_depth
from gcrafter.poses.residuals import Pairs, pair_residuals, robust_loss, robust_weight
from gcrafter.poses.tracks import make_windows
from gcrafter.poses.writers import colmap_quaternion


def _random_rotations(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(n, 3, generator=g, dtype=torch.float64)
    w = w / w.norm(dim=-1, keepdim=True) * torch.rand(n, 1, generator=g, dtype=torch.float64) * np.pi
    return roma.rotvec_to_rotmat(w)


def test_rotation_vector_round_trip_and_orthonormal():
    R = _random_rotations(64)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(64, 3, 3), atol=1e-12)
    assert torch.allclose(torch.det(R), torch.ones(64, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(roma.rotvec_to_rotmat(roma.rotmat_to_rotvec(R)), R, atol=1e-9)
    # a known rotation: 90 degrees about z maps x to y
    Rz = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64))
    assert torch.allclose(Rz @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 1, 0], dtype=torch.float64), atol=1e-12)


def test_rotation_vector_gradient_finite_at_zero():
    """The LM Jacobians are taken at zero rotation increments."""
    w = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    roma.rotvec_to_rotmat(w)[0, 1].backward()
    assert torch.isfinite(w.grad).all() and abs(float(w.grad[2]) + 1.0) < 1e-12  # dR01/dwz = -1


def test_colmap_quaternions_including_half_turns():
    R = torch.cat([_random_rotations(32, 1), roma.rotvec_to_rotmat(torch.tensor([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi]], dtype=torch.float64))])
    q = colmap_quaternion(R)  # (qw, qx, qy, qz)
    assert torch.allclose(q.norm(dim=-1), torch.ones(len(q), dtype=torch.float64))
    assert (q[:, 0] >= 0).all()
    assert torch.allclose(roma.unitquat_to_rotmat(roma.quat_wxyz_to_xyzw(q)), R, atol=1e-10)
    assert torch.allclose(colmap_quaternion(torch.eye(3, dtype=torch.float64)), torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))
    # 90 degrees about z: (cos 45, 0, 0, sin 45) with the scalar first
    Rz = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64))
    assert torch.allclose(colmap_quaternion(Rz), torch.tensor([np.sqrt(0.5), 0, 0, np.sqrt(0.5)], dtype=torch.float64))


def test_pose_inverse_and_rotation_angle():
    R = _random_rotations(16, 2)
    P = roma.Rigid(R, torch.randn(16, 3, dtype=torch.float64)).to_homogeneous()
    P_inv = roma.Rigid(R, P[:, :3, 3]).inverse().to_homogeneous()
    assert torch.allclose(P_inv @ P, torch.eye(4, dtype=torch.float64).expand(16, 4, 4), atol=1e-12)
    assert torch.allclose(rotation_angle_deg(roma.rotvec_to_rotmat(torch.tensor([0.3, 0, 0], dtype=torch.float64))),
                          torch.tensor(np.rad2deg(0.3), dtype=torch.float64))
    half = roma.rotvec_to_rotmat(torch.tensor([0.0, np.pi, 0], dtype=torch.float64))
    assert abs(float(rotation_angle_deg(half)) - 180.0) < 1e-9


def test_first_order_rotation_increments_give_the_exact_jacobian():
    """The LM Jacobians (at zero increments) equal those of rotating exactly with ``roma.rotvec_to_rotmat``."""
    g = torch.Generator().manual_seed(5)
    P = 40
    R_i, R_j = _random_rotations(P, 6), _random_rotations(P, 7)
    t_i, t_j = (0.3 * torch.randn(P, 3, generator=g, dtype=torch.float64) for _ in range(2))
    one = torch.ones(P, dtype=torch.float64)
    K = torch.tensor([50.0, 52.0, 31.5, 23.5], dtype=torch.float64).expand(P, 4)
    uv = torch.rand(P, 2, generator=g, dtype=torch.float64) * 60
    z = 2.0 + torch.rand(P, generator=g, dtype=torch.float64)
    idx = torch.arange(P)
    pairs = Pairs(idx, idx, idx * 0, idx * 0 + 1, uv, z, uv.flip(0), z.flip(0))

    def jacobians(linear: bool) -> torch.Tensor:
        w = torch.zeros(P, 6, dtype=torch.float64, requires_grad=True)
        if linear:
            r, _ = pair_residuals(R_i, t_i, R_j, t_j, one, one, K, K, pairs, 0.1, w[:, :3], w[:, 3:])
        else:
            Ri, Rj = roma.rotvec_to_rotmat(w[:, :3]) @ R_i, roma.rotvec_to_rotmat(w[:, 3:]) @ R_j
            r, _ = pair_residuals(Ri, t_i, Rj, t_j, one, one, K, K, pairs, 0.1)
        return torch.stack([torch.autograd.grad(r[:, k].sum(), w, retain_graph=k < 2)[0] for k in range(3)], 1)

    exact, linear = jacobians(False), jacobians(True)  # [P, 3, 6]
    assert exact.abs().max() > 1.0 and torch.allclose(linear, exact, rtol=1e-10, atol=1e-10)
    r0, _ = pair_residuals(R_i, t_i, R_j, t_j, one, one, K, K, pairs, 0.1, torch.zeros(P, 3, dtype=torch.float64), torch.zeros(P, 3, dtype=torch.float64))
    assert torch.equal(r0, pair_residuals(R_i, t_i, R_j, t_j, one, one, K, K, pairs, 0.1)[0])


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_transform(with_scale):
    """``roma.rigid_points_registration`` as the initialisation (rigid, weighted) and the sim3 alignment use it."""
    g = torch.Generator().manual_seed(3)
    src = torch.randn(50, 3, generator=g, dtype=torch.float64)
    R = _random_rotations(1, 4)[0]
    s_true = 2.5 if with_scale else 1.0
    t = torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    dst = s_true * src @ R.T + t
    Rh, th, *s = roma.rigid_points_registration(src, dst, compute_scaling=with_scale)
    assert abs(float(s[0] if s else 1.0) - s_true) < 1e-10
    assert torch.allclose(Rh, R, atol=1e-10) and torch.allclose(th, t, atol=1e-10)
    # weights: a gross outlier with zero weight changes nothing
    dst2 = dst.clone()
    dst2[0] += 100.0
    w = torch.ones(50, dtype=torch.float64)
    w[0] = 0
    Rw, tw, *_ = roma.rigid_points_registration(src, dst2, weights=w, compute_scaling=with_scale)
    assert torch.allclose(Rw, R, atol=1e-10) and torch.allclose(tw, t, atol=1e-9)


def test_estimate_intrinsics_shared_per_frame_square():
    H, W = 24, 32
    K = torch.tensor([[30.0, 28.0, 15.2, 11.9], [33.0, 31.0, 16.0, 12.5]], dtype=torch.float64)
    depth = 1.0 + torch.rand(2, H, W, dtype=torch.float64)
    pm = depth_to_points(depth, K)  # [2, H, W, 3]
    mask = torch.ones(2, H, W, dtype=torch.bool)
    mask[:, :3] = False  # invalid rows are ignored
    pm[:, :3] = float("nan")
    Kf = estimate_intrinsics(pm, mask, shared=False)
    assert torch.allclose(Kf, K, atol=1e-8)
    Ks = estimate_intrinsics(pm[:1].expand(2, H, W, 3), mask, shared=True)
    assert Ks.shape == (2, 4) and torch.allclose(Ks[1], K[0], atol=1e-8)
    sq = torch.tensor([[29.0, 29.0, 15.5, 11.5]], dtype=torch.float64)
    Kq = estimate_intrinsics(depth_to_points(depth[:1], sq), None, shared=True, square=True)
    assert torch.allclose(Kq, sq, atol=1e-8)
    with pytest.raises(ValueError, match="fewer than 10 valid"):
        estimate_intrinsics(pm, torch.zeros_like(mask), shared=True)


def test_sample_depth_bilinear_validity_and_edges():
    depth = torch.tensor([[[1.0, 2.0, 3.0], [2.0, 3.0, 4.0], [3.0, 4.0, 50.0]]], dtype=torch.float64)  # [1, 3, 3]
    valid = torch.ones(1, 3, 3, dtype=torch.bool)
    uv = torch.tensor([[0.5, 0.5], [1.0, 0.25], [1.5, 1.5], [2.0, 2.0], [-0.1, 0.0], [0.2, 2.2]], dtype=torch.float64)
    f = torch.zeros(len(uv), dtype=torch.long)
    z, ok = sample_depth(depth, valid, f, uv, edge_threshold=100.0)
    assert ok[:4].all() and not ok[4:].any()  # outside the image
    assert abs(float(z[0]) - 2.0) < 1e-12 and abs(float(z[1]) - 2.25) < 1e-12
    assert abs(float(z[3]) - 50.0) < 1e-12  # the last pixel centre itself is inside
    _, ok_edge = sample_depth(depth, valid, f, uv, edge_threshold=0.5)
    assert not ok_edge[2]  # neighbours 3, 4, 4, 50 straddle a jump
    valid[0, 0, 0] = False
    _, ok_mask = sample_depth(depth, valid, f, uv, edge_threshold=100.0)
    assert not ok_mask[0] and ok_mask[1] and ok_mask[2]  # an invalid neighbour rejects only samples using it


def test_make_windows():
    assert make_windows(10, 12, 6) == [(0, 10)]
    assert make_windows(24, 12, 6) == [(0, 12), (6, 18), (12, 24)]
    w = make_windows(110, 12, 6)
    assert w[0] == (0, 12) and w[-1][1] == 110 and all(b - a <= 12 for a, b in w)
    assert all(w[i + 1][0] - w[i][0] == 6 for i in range(len(w) - 1))
    assert all(w[i][1] - w[i + 1][0] >= 6 for i in range(len(w) - 1))  # overlaps hold 6 frames
    with pytest.raises(ValueError, match="--overlap"):
        make_windows(20, 12, 12)


@pytest.mark.parametrize("kind", ["huber", "cauchy", "l2"])
def test_robust_weight_matches_loss_gradient(kind):
    r2 = torch.tensor([0.01, 0.5, 1.0, 4.0, 25.0], dtype=torch.float64, requires_grad=True)
    robust_loss(r2, kind, 1.0).sum().backward()
    assert torch.allclose(robust_weight(r2.detach(), kind, 1.0), 2 * r2.grad, atol=1e-12)


def test_trajectory_errors_invariant_to_similarity():
    from gcrafter.poses.synthetic import make_trajectory

    gt = make_trajectory("orbit", 12)
    S = np.eye(4)
    S[:3, :3] = roma.rotvec_to_rotmat(torch.tensor([0.2, -0.5, 0.1], dtype=torch.float64)).numpy()
    S[:3, 3] = [1.0, 2.0, -3.0]
    est = S @ gt
    est[:, :3, 3] *= 0.5  # a global scale (and the similarity) leave every error at zero
    err = trajectory_errors(est, gt)
    assert err["ate"] < 1e-9 and err["rre_deg"] < 1e-6 and err["are_deg"] < 1e-6 and err["rte"] < 1e-9
    assert abs(err["scale"] - 2.0) < 1e-9
    noisy = gt.copy()
    noisy[5, :3, 3] += 0.1
    assert trajectory_errors(noisy, gt)["ate"] > 0.01


def test_trajectory_errors_pure_rotation_counts_spurious_translation():
    # a camera that only turns: the centres fix no sim3 scale, which must not shrink the estimate onto a point
    T = 10
    gt = np.tile(np.eye(4), (T, 1, 1))
    gt[:, :3, :3] = roma.rotvec_to_rotmat(torch.tensor([[0.0, 0.05 * k, 0.0] for k in range(T)], dtype=torch.float64)).numpy()
    est = gt.copy()
    est[:, :3, 3] = np.random.default_rng(0).normal(size=(T, 3)) * 0.2
    err = trajectory_errors(est, gt)
    assert err["scale"] == 1.0 and err["ate"] > 0.1 and err["rte"] > 0.1, err
    assert trajectory_errors(gt, gt)["ate"] == 0.0
