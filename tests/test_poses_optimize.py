"""Pose optimisation on known-trajectory scenes: exact tracks, noisy point maps, dynamic objects, focal."""

from __future__ import annotations

import numpy as np
import pytest

from gcrafter.poses.optimize import PoseConfig
from gcrafter.poses.reconstruct import ReconstructConfig, estimate_cameras
from gcrafter.poses.synthetic import TRAJECTORIES, gt_tracks, perturb_point_map, render_clip
from gcrafter.poses.tracks import make_windows
from tests.poses_fixtures import clip, one_thread, pose_errors, relative_gt  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")
FRAMES = 16


def _solve(c, point_map, tracks, dynamic=None, K=None, **pose_kw):
    cfg = ReconstructConfig(pose=PoseConfig(**pose_kw))
    est = estimate_cameras(point_map, c.mask, tracks=tracks, dynamic=dynamic, K=c.K if K is None else K, cfg=cfg, progress=False)
    return est, pose_errors(est.result.c2w.numpy(), relative_gt(c))


def _tracks(c, include_dynamic=False, per_window=60):
    return gt_tracks(c, make_windows(c.depth.shape[0], 12, 6), per_window, include_dynamic=include_dynamic, seed=1)


def test_exact_tracks_and_point_maps_recover_poses():
    c = clip("orbit", FRAMES)
    est, (rot, trans) = _solve(c, c.point_map, _tracks(c))
    assert rot < 0.05 and trans < 0.005, (rot, trans)
    assert est.stats["reproj_median_px"] < 0.05
    assert 0 < est.stats["iterations"] <= 15  # converged well before the cap of 50 (the LM stopping rule)
    assert est.stats["loss_final"] <= est.stats["loss_init"]
    assert np.allclose(est.result.c2w[0].numpy(), np.eye(4))  # gauge: frame 0 is the identity


def test_noisy_point_maps_degrade_gracefully():
    c = clip("shake", FRAMES)
    tr = _tracks(c)
    errs = []
    for noise, smooth in [(0.0, 0), (0.02, 0), (0.05, 9)]:
        _, (rot, trans) = _solve(c, perturb_point_map(c.point_map, noise, 0.0, smooth=smooth, seed=2), tr)
        errs.append(rot)
    assert errs[0] < 0.05 and errs[-1] < 1.0, errs  # still well below a degree with 5 % smooth depth noise
    assert errs[2] > errs[0]


def test_depth_scale_absorbs_flicker():
    c = clip("pan", FRAMES)
    tr = _tracks(c)
    pm = perturb_point_map(c.point_map, 0.0, 0.04, seed=3)  # 4 % per-frame scale flicker
    _, (rot_plain, _) = _solve(c, pm, tr)
    est, (rot_scaled, _) = _solve(c, pm, tr, optimize_depth_scale=True)
    assert rot_plain < 2.0  # graceful without the correction ...
    assert rot_scaled < 0.05 < rot_plain, (rot_plain, rot_scaled)  # ... and removed with it
    assert est.result.depth_scale[0] == 1.0


def test_dynamic_object_masked_out_does_not_bias():
    c = clip("pan", FRAMES)
    assert c.dynamic.mean() > 0.05  # the ball covers a good part of the view
    tr = _tracks(c, include_dynamic=True, per_window=80)
    _, (rot_raw, _) = _solve(c, c.point_map, tr, loss="huber", lm_iters=8)
    est, (rot_masked, trans_masked) = _solve(c, c.point_map, tr, dynamic=c.dynamic)
    assert rot_raw > 1.0, rot_raw  # tracks on the moving ball drag the cameras ...
    assert rot_masked < 0.05 and trans_masked < 0.005, (rot_masked, trans_masked)  # ... unless masked
    assert est.stats["hidden_dynamic_observations"] > 0


def test_focal_scale_is_recovered():
    c = clip("forward", FRAMES)
    K_wrong = c.K * np.array([0.93, 0.93, 1.0, 1.0])
    tr = _tracks(c)
    _, (rot_fixed, _) = _solve(c, c.point_map, tr, K=K_wrong, lm_iters=5)
    est, (rot, _) = _solve(c, c.point_map, tr, K=K_wrong, optimize_focal=True)
    assert abs(est.stats["focal_scale"] - 1 / 0.93) < 2e-3
    assert rot < 0.05 < rot_fixed


def test_unknown_options_are_rejected():
    c = clip("orbit", FRAMES)
    tr = _tracks(c, per_window=10)
    with pytest.raises(ValueError, match="init"):
        _solve(c, c.point_map, tr, init="random")
    with pytest.raises(ValueError, match="robust loss"):
        _solve(c, c.point_map, tr, loss="tukey")


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", TRAJECTORIES)
def test_longer_clips_all_trajectories(trajectory):
    c = render_clip(trajectory, 40, moving_object=True, seed=4)
    _, (rot, trans) = _solve(c, c.point_map, _tracks(c, include_dynamic=True, per_window=150), dynamic=c.dynamic)
    assert rot < 0.1 and trans < 0.01, (rot, trans)


def test_all_invalid_frames_are_named_and_the_world_is_the_first_observed_camera(caplog):
    c = clip("forward", FRAMES)
    mask = c.mask.copy()
    mask[:2] = False  # two all-invalid leading frames (say a fade-in)
    cfg = ReconstructConfig(pose=PoseConfig(optimize_depth_scale=True))
    with caplog.at_level("WARNING", logger="gcrafter.poses"):
        est = estimate_cameras(c.point_map, mask, tracks=_tracks(c), K=c.K, cfg=cfg, progress=False)
    assert "frames 0-1: no tracked point with valid depth; the world is camera 2" in caplog.text, caplog.text
    c2w = est.result.c2w.numpy()
    assert np.array_equal(c2w[:3], np.tile(np.eye(4), (3, 1, 1))) and est.result.depth_scale[2] == 1.0
    rot, trans = pose_errors(c2w[2:], np.linalg.inv(c.c2w[2]) @ c.c2w[2:])
    assert rot < 0.05 and trans < 0.005, (rot, trans)
    # frame 3 is the only link between the first window and the rest: without it, frames 3-15 float
    mask = c.mask.copy()
    mask[3] = False
    tracks = gt_tracks(c, make_windows(FRAMES, 4, 1), 40, include_dynamic=False, seed=1)
    caplog.clear()
    with caplog.at_level("WARNING", logger="gcrafter.poses"):
        est = estimate_cameras(c.point_map, mask, tracks=tracks, K=c.K, cfg=ReconstructConfig(window=4, overlap=1), progress=False)
    assert "frames 3-15: no track with valid depth links them to camera 0" in caplog.text, caplog.text
    assert est.stats["unlinked_frames"] == 13 and est.stats["unobserved_frames"] == 1
