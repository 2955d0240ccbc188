"""Fused static cloud and per-frame dynamic points from point maps and poses."""

from __future__ import annotations

import numpy as np
import pytest

from gcrafter.poses.fusion import auto_voxel_size, depth_edges, fuse_point_maps, voxel_downsample
from tests.poses_fixtures import clip, relative_gt


def test_voxel_downsample_averages_cells():
    pts = np.array([[0.01, 0.01, 0.01], [0.09, 0.09, 0.09], [0.15, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    cols = np.array([[0, 0, 0], [100, 100, 100], [255, 0, 0], [0, 255, 0]], np.uint8)
    p, c = voxel_downsample(pts, cols, 0.1)
    assert len(p) == 3
    i = int(np.argmin(np.abs(p[:, 0] - 0.05)))
    assert np.allclose(p[i], [0.05, 0.05, 0.05]) and c[i].tolist() == [50, 50, 50]
    assert voxel_downsample(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), 0.1)[0].shape == (0, 3)


def test_depth_edges_marks_jumps_only():
    d = np.ones((8, 8), np.float32)
    d[:, 4:] = 2.0
    d[0, 0] = 1.01  # a 1 % step is no edge
    e = depth_edges(d, 0.05, dilate=0)
    assert e[:, 3:5].all() and not e[:, :3].any() and not e[:, 5:].any()


def test_fusion_with_true_poses_lies_on_the_surfaces():
    c = clip("orbit", 16)
    c2w = relative_gt(c)
    K = np.broadcast_to(c.K, (16, 4))
    cloud = fuse_point_maps(c.depth, c.mask, c2w, K, c.frames, dynamic=c.dynamic, voxel=0.05, progress=False)
    assert cloud.voxel == 0.05 and len(cloud.points) > 1000 and cloud.colors.dtype == np.uint8
    # every fused static point re-projects onto the frame-8 depth map (unless occluded there)
    w2c = np.linalg.inv(c2w[8])
    Xc = cloud.points @ w2c[:3, :3].T + w2c[:3, 3]
    z = Xc[:, 2]
    u = K[8, 0] * Xc[:, 0] / z + K[8, 2]
    v = K[8, 1] * Xc[:, 1] / z + K[8, 3]
    inside = (z > 0) & (u >= 0) & (u <= 127) & (v >= 0) & (v <= 95)
    zr = c.depth[8][np.rint(v[inside]).astype(int), np.rint(u[inside]).astype(int)]
    front = z[inside] <= zr * 1.05
    rel = np.abs(z[inside][front] - zr[front]) / zr[front]
    assert front.mean() > 0.6 and np.mean(rel < 0.03) > 0.95, (front.mean(), np.mean(rel < 0.03))
    # dynamic points of each frame lie on the ball at that frame
    w0 = np.linalg.inv(c.c2w[0])
    for t in (0, 7, 15):
        p, col = cloud.dynamic_at(t)
        assert len(p) > 20 and len(col) == len(p)
        centre = w0[:3, :3] @ c.object_centers[t] + w0[:3, 3]
        r = np.linalg.norm(p - centre, axis=1)
        assert np.abs(r - c.object_radius).max() < 0.05, np.abs(r - c.object_radius).max()
    assert np.array_equal(np.unique(cloud.dynamic_frame), np.arange(16))


def test_fusion_stride_and_auto_voxel():
    c = clip("orbit", 16)
    K = np.broadcast_to(c.K, (16, 4))
    vox = auto_voxel_size(c.depth, c.mask, K)
    assert vox == pytest.approx(2 * np.median(c.depth) / c.K[0], rel=1e-6)
    full = fuse_point_maps(c.depth, c.mask, relative_gt(c), K, c.frames, progress=False)
    sparse = fuse_point_maps(c.depth, c.mask, relative_gt(c), K, c.frames, stride=8, progress=False)
    assert full.voxel == pytest.approx(vox) and len(sparse.points) < len(full.points)
    assert len(full.dynamic_points) == 0  # no dynamic masks: everything is static
