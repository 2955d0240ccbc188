"""The mask-aware depth resampling rule on analytic scenes: a smooth surface stays smooth, an edge stays
sharp, an invalid pixel never leaks, and the intrinsics follow exactly (augmentation and shard build)."""

from __future__ import annotations

import numpy as np
import pytest

from data_prep.analytic_scenes import edge_band, flying_pixels, normal_error_deg, render, scene_camera
from data_prep.build import cover_resize_frame
from data_prep.readers.base import RawFrame
from gcrafter.data.resample import (
    MAX_REL_SPREAD,
    crop_intrinsics_np,
    nearest_indices,
    resample_depth,
    resample_nearest,
    zoom_crop,
)

H, W = 96, 192
HFOV = 40.0  # degrees: at this small size a wider view would make the slanted planes grazing (> 5% a pixel)
# (input h, w, output h, w, zoom): the random-resize zoom, a build-time shrink and a 3DKenBurns-like upsample
CROPS = [(H, W, H, W, 1.25), (H, W, H, W, 1.5), (144, 288, H, W, 1.0), (128, 128, H, W, 1.0)]


def _resampled(scene: str, case):
    ih, iw, oh, ow, zoom = case
    K = scene_camera(ih, iw, HFOV)
    depth, label, _ = render(scene, K, ih, iw)
    crop = zoom_crop(ih, iw, oh, ow, zoom)
    K_out = crop_intrinsics_np(K, crop)
    true, true_label, normals = render(scene, K_out, oh, ow)
    return depth, label, crop, resample_depth(depth.astype(np.float32), crop), K_out, true, true_label, normals


@pytest.mark.parametrize("case", CROPS)
@pytest.mark.parametrize("scene", ["plane_45", "plane_60", "sphere"])
def test_smooth_surfaces_stay_smooth(scene, case):
    *_, out, K_out, true, label, normals = _resampled(scene, case)
    away = ~edge_band(label, 3) & (label > 0)
    rel = np.abs(out[away] - true[away]) / true[away]
    # bilinear of a smooth surface: second-order error only, (relative depth change per pixel)^2 / 4 at most
    assert rel.max() < 1e-3 and rel.mean() < 5e-5
    assert normal_error_deg(out, K_out, normals, away).mean() < 0.05
    # nearest resampling of the same depth is a staircase (for scale: the rule is what removes it)
    nearest = resample_nearest(_resampled(scene, case)[0].astype(np.float32), zoom_crop(*case))
    if case[:2] == (H, W):
        assert normal_error_deg(nearest, K_out, normals, away).mean() > 2.0


@pytest.mark.parametrize("case", CROPS)
@pytest.mark.parametrize("scene", ["step", "sphere"])
def test_edges_stay_sharp(scene, case):
    depth, _, crop, out, K_out, *_ = _resampled(scene, case)
    assert flying_pixels(out, scene, K_out).sum() == 0
    rows, cols = nearest_indices(crop)
    nearest = depth[rows[:, None], cols[None, :]]
    ok = nearest > 0
    assert np.all(np.abs(out[ok] - nearest[ok]) <= MAX_REL_SPREAD * nearest[ok] * (1 + 1e-6))


@pytest.mark.parametrize("case", CROPS)
def test_invalid_never_leaks(case):
    ih, iw, oh, ow, zoom = case
    K = scene_camera(ih, iw, HFOV)
    depth, label, _ = render("plane_45", K, ih, iw)
    rng = np.random.default_rng(0)
    mask = (label > 0) & (rng.random((ih, iw)) > 0.1)  # holes everywhere
    mask[:, : iw // 3] &= rng.random((ih, iw // 3)) > 0.5
    poisoned = np.where(mask, depth, 1e6).astype(np.float32)  # what an invalid pixel holds must never show
    crop = zoom_crop(ih, iw, oh, ow, zoom)
    out = resample_depth(poisoned, crop, mask=mask)
    np.testing.assert_array_equal(out > 0, resample_nearest(mask, crop))  # validity: the nearest sample's
    true, _, _ = render("plane_45", crop_intrinsics_np(K, crop), oh, ow)
    valid = out > 0
    assert np.all(np.abs(out[valid] - true[valid]) / true[valid] < 0.02)  # one surface, at most a pixel away
    nan = np.where(mask, depth, np.nan).astype(np.float32)  # NaN / inf as invalid without a mask
    np.testing.assert_array_equal(resample_depth(nan, crop), out)


def test_identity_crop_is_exact_and_zero_weight_taps_need_not_be_valid():
    depth, label, _ = render("step", scene_camera(H, W, HFOV), H, W)
    z = np.where(label > 0, depth, 0).astype(np.float32)
    np.testing.assert_array_equal(resample_depth(z, zoom_crop(H, W, H, W, 1.0)), z)
    crop = zoom_crop(3 * H, 3 * W, H, W, 1.0)  # an exact 3x shrink: every output centre is an input centre
    big = np.repeat(np.repeat(z, 3, 0), 3, 1)  # [3H, 3W]
    big[1::3, 1::3] = z  # the sampled centres
    big[0::3] = 0.0  # neighbours with zero weight: invalid, and they must not matter
    np.testing.assert_array_equal(resample_depth(big, crop), z)


def test_build_resize_uses_the_rule_and_exact_intrinsics():
    K = scene_camera(128, 128, HFOV)
    depth, label, _ = render("plane_45", K, 128, 128)
    raw = RawFrame(rgb=np.zeros((128, 128, 3), np.uint8), depth=depth.astype(np.float32), mask=label > 0, K=K,
                   frame_id=0)
    frame = cover_resize_frame(raw, H, W)  # upsampled 1.5x, cropped
    true, true_label, normals = render("plane_45", frame.K, H, W)
    away = ~edge_band(true_label, 2)
    np.testing.assert_array_equal(frame.mask, frame.depth > 0)
    assert (np.abs(frame.depth[away] - true[away]) / true[away]).max() < 5e-4
    assert normal_error_deg(frame.depth, frame.K, normals, away).mean() < 0.05
