"""Loader fast paths that must not change results: nearest resampling by two takes, the one-pass bilinear
zoom, scalar intrinsics, recycled depth tables and memoised meta."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gcrafter.data import decode
from gcrafter.data.codec import CorruptMember, encode_meta
from gcrafter.data.resample import (
    crop_intrinsics_np,
    crop_intrinsics_one,
    nearest_indices,
    resample_nearest,
    resample_rgb,
    take_nearest,
    zoom_crop,
)

CASES = [(24, 40, 16, 32, 1.0), (24, 40, 16, 32, 1.37), (320, 640, 320, 640, 1.5), (30, 20, 16, 32, 1.2),
         (100, 180, 16, 32, 1.0), (100, 180, 16, 32, 1.8)]


@pytest.mark.parametrize("case", CASES)
def test_take_nearest_equals_fancy_indexing(case):
    crop = zoom_crop(*case)
    rng = np.random.default_rng(0)
    codes = rng.integers(0, 65536, (crop.in_h, crop.in_w), dtype=np.uint16)
    rows, cols = nearest_indices(crop)
    want = codes[rows[:, None], cols[None, :]]
    np.testing.assert_array_equal(take_nearest(codes, (rows, cols)), want)
    mask = codes > 30000
    np.testing.assert_array_equal(resample_nearest(mask, crop), mask[rows[:, None], cols[None, :]])


def _enlarges(case) -> bool:
    crop = zoom_crop(*case)
    return crop.resized_h > crop.in_h or crop.resized_w > crop.in_w


@pytest.mark.parametrize("case", [c for c in CASES if _enlarges(c)])  # shrinks keep resize (area) then crop
def test_bilinear_zoom_matches_resize_then_crop(case):
    crop = zoom_crop(*case)
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (crop.in_h, crop.in_w, 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (5, 5), 1.5)  # image-like, so interpolation rounding stays within a level
    ref = cv2.resize(img, (crop.resized_w, crop.resized_h), interpolation=cv2.INTER_LINEAR)
    ref = ref[crop.y0 : crop.y0 + crop.out_h, crop.x0 : crop.x0 + crop.out_w]
    out = resample_rgb(img, crop)
    assert out.shape == (crop.out_h, crop.out_w, 3) and out.dtype == np.uint8 and out.flags.c_contiguous
    assert np.abs(out.astype(int) - ref.astype(int)).max() <= 1


def test_bilinear_zoom_samples_the_pixel_centre_mapping():
    """On a horizontal ramp ``I(x) = 2x`` every output pixel holds ``2 * ((j + x0 + 0.5) / sx - 0.5)``."""
    crop = zoom_crop(20, 100, 20, 100, 1.3)
    x = np.arange(100, dtype=np.float64)
    img = np.repeat(np.repeat((2 * x).astype(np.uint8)[None, :, None], 20, 0), 3, 2)
    out = resample_rgb(img, crop)[10, :, 0].astype(float)
    j = np.arange(100)
    src = np.clip((j + crop.x0 + 0.5) / crop.scale_x - 0.5, 0, 99)
    np.testing.assert_allclose(out, 2 * src, atol=1.0)


@pytest.mark.parametrize("case", CASES)
def test_scalar_intrinsics_equal_the_array_formula(case):
    crop = zoom_crop(*case)
    K = np.array([512.3, 498.7, 20.1, 11.9])
    assert crop_intrinsics_one(K, crop) == tuple(crop_intrinsics_np(K[None], crop)[0])


def _meta(n=2):
    return {"schema": 1, "dataset": "fake", "sequence": "s", "frame_ids": list(range(n)), "height": 4,
            "width": 8, "K": [[4.0, 4.0, 3.5, 1.5]] * n, "metric": True, "depth_range": [1.0, 2.0], "video": True}


def test_meta_is_shared_by_equal_bytes_and_errors_name_the_sample():
    data = encode_meta(_meta())
    a, b = {"meta.json": data, "__key__": "s/000000"}, {"meta.json": bytes(data), "__key__": "s/000004"}
    assert decode.sample_meta(a) is decode.sample_meta(b)
    bad = {"meta.json": b"{not json", "__key__": "s/000008", "__url__": "x.tar"}
    for _ in range(2):  # errors are not memoised: each visit reports
        with pytest.raises(CorruptMember, match=r"x\.tar:s/000008/meta\.json"):
            decode.sample_meta(dict(bad))
