"""Built-in Lucas-Kanade tracker on rendered textured frames, and poses from its tracks."""

from __future__ import annotations

import numpy as np
import pytest

from gcrafter.poses.reconstruct import ReconstructConfig, avoid_mask, estimate_cameras
from gcrafter.poses.synthetic import project_points, surface_points
from gcrafter.poses.tracks import LKConfig, Tracks, make_windows, mask_tracks, track_lk
from tests.poses_fixtures import clip, one_thread, pose_errors, relative_gt  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")
FRAMES = 16


def _track_errors(c, tracks: Tracks) -> np.ndarray:
    """Pixel distance of every visible tracked position to the exact projection of its seed point."""
    errs = []
    first = tracks.visible.argmax(1)
    for s in np.unique(first):
        sel = np.nonzero(first == s)[0]
        Xw, _, on_obj = surface_points(c, int(s), tracks.xy[sel, s].astype(np.float64))
        for k in range(int(s) + 1, tracks.num_frames):
            v = tracks.visible[sel, k]
            if v.any():
                p, _ = project_points(c, Xw[v], on_obj[v], int(s), k)
                errs.append(np.linalg.norm(tracks.xy[sel[v], k] - p, axis=1))
    return np.concatenate(errs)


def test_lk_tracks_match_ground_truth_and_avoid_dynamic_pixels():
    c = clip("orbit", FRAMES)
    windows = make_windows(FRAMES, 12, 6)
    avoid = avoid_mask(c.depth, c.dynamic, 0.05, LKConfig().win_size)  # what estimate_cameras passes
    tr = track_lk(c.frames, windows, dynamic=avoid, cfg=LKConfig(max_corners=150), progress=False)
    assert tr.num_tracks > 200 and set(np.unique(tr.window)) == {0, 1}
    for w, (s, e) in enumerate(windows):  # a windowed track lives inside its window
        vis = tr.visible[tr.window == w]
        assert not vis[:, :s].any() and not vis[:, e:].any()
    err = _track_errors(c, tr)
    assert np.median(err) < 0.25 and np.quantile(err, 0.9) < 0.75, (np.median(err), np.quantile(err, 0.9))
    # no visible observation sits on the moving ball
    x = np.clip(np.rint(np.nan_to_num(tr.xy[..., 0])), 0, 127).astype(int)
    y = np.clip(np.rint(np.nan_to_num(tr.xy[..., 1])), 0, 95).astype(int)
    on_ball = c.dynamic[np.arange(FRAMES)[None, :], y, x] & tr.visible
    assert on_ball.sum() == 0


def test_lk_reseeds_and_forward_backward_drops_broken_frames():
    c = clip("shake", FRAMES)
    frames = np.array(c.frames)
    rng = np.random.default_rng(0)
    frames[8] = rng.integers(0, 255, frames[8].shape, dtype=np.uint8)  # an unrelated frame mid-window
    tr = track_lk(frames, [(0, FRAMES)], cfg=LKConfig(max_corners=120), progress=False)
    alive_before = tr.visible[:, 7].sum()
    survivors = (tr.visible[:, 7] & tr.visible[:, 8]).sum()
    assert survivors < 0.1 * alive_before  # the check kills tracks across the broken frame ...
    started_late = tr.visible[:, 9:].any(1) & ~tr.visible[:, :8].any(1)
    assert started_late.sum() > 50  # ... and re-seeding replaces them
    assert tr.visible[:, 12].sum() > 0.5 * alive_before


def test_mask_tracks_hides_dynamic_observations():
    xy = np.array([[[5.0, 5.0], [6.0, 5.0]], [[1.0, 1.0], [1.0, 1.0]]], np.float32)  # [2 tracks, 2 frames]
    dyn = np.zeros((2, 10, 10), bool)
    dyn[1, 5, 6] = True
    masked, hidden = mask_tracks(Tracks.global_tracks(xy), dyn)
    assert hidden == 1 and masked.visible.tolist() == [[True, False], [True, True]]


def test_poses_from_builtin_tracker_on_rendered_frames():
    c = clip("pan", FRAMES)
    cfg = ReconstructConfig(tracker=LKConfig(max_corners=150))
    est = estimate_cameras(c.point_map, c.mask, c.frames, c.dynamic, K=c.K, cfg=cfg, progress=False)
    rot, trans = pose_errors(est.result.c2w.numpy(), relative_gt(c))
    assert rot < 0.5 and trans < 0.05, (rot, trans)
    assert est.stats["track_source"] == "lk" and est.stats["reproj_median_px"] < 0.5


def test_estimate_cameras_rejects_mismatched_inputs():
    c = clip("pan", FRAMES)
    with pytest.raises(ValueError, match="frames have shape"):
        estimate_cameras(c.point_map, c.mask, c.frames[:-1], K=c.K, progress=False)
    with pytest.raises(ValueError, match="dynamic masks have shape"):
        estimate_cameras(c.point_map, c.mask, c.frames, c.dynamic[:, :-1], K=c.K, progress=False)
    with pytest.raises(ValueError, match="at least 2 frames"):
        estimate_cameras(c.point_map[:1], c.mask[:1], c.frames[:1], K=c.K, progress=False)
    with pytest.raises(ValueError, match="needs the video frames"):
        estimate_cameras(c.point_map, c.mask, K=c.K, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["orbit", "forward", "pan", "shake"])
def test_builtin_tracker_sub_degree_on_longer_clips(trajectory):
    from gcrafter.poses.metrics import trajectory_errors
    from gcrafter.poses.synthetic import render_clip

    c = render_clip(trajectory, 40, height=144, width=192, moving_object=True, seed=6)
    est = estimate_cameras(c.point_map, c.mask, c.frames, c.dynamic, progress=False)  # intrinsics fitted
    err = trajectory_errors(est.result.c2w.numpy(), c.c2w)
    assert err["are_max_deg"] < 1.0 and err["rre_deg"] < 0.1 and err["ate_rel"] < 0.05, err


def test_per_frame_intrinsics_on_an_all_invalid_frame_names_the_flag():
    from gcrafter.poses.reconstruct import resolve_intrinsics

    c = clip("orbit", 16)
    mask = c.mask.copy()
    mask[4] = False
    K, src = resolve_intrinsics(c.point_map, mask, None, "shared", False)  # one fit for the clip still works
    assert src == "shared fit" and np.allclose(K[4], c.K, rtol=1e-4)
    with pytest.raises(ValueError, match=r"--intrinsics per-frame: .*frame 4 .*use --intrinsics shared or give --K"):
        resolve_intrinsics(c.point_map, mask, None, "per-frame", False)
