"""Prior post-processing: parity with the released ``produce_priors``, streamed statistics, resize."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from gcrafter.geometry import nf_from_points
from gcrafter.models.prior_post import (
    PriorStatsAccumulator,
    apply_prior_stats,
    intrinsic_map_from_xy,
    postprocess_prior,
    prior_stats_whole,
    resize_prior_maps,
    robust_min_max,
    sanitize_prior,
)
from tests.pipeline_fixtures import ContentPrior, smooth_video
from tests.released_reference import ReleasedPipeline
from tests.released_reference import robust_min_max as released_robust_min_max


def random_prior(T=5, H=12, W=16, seed=0, all_invalid_frame=True):
    g = torch.Generator().manual_seed(seed)
    depth = 0.5 + 4 * torch.rand(T, H, W, generator=g)
    depth[0, :3] = 1e-5  # below the 1e-3 clamp
    f = 10 + 3 * torch.rand(T, 1, 1, generator=g)
    u = (torch.arange(W) - (W - 1) / 2) / f
    v = (torch.arange(H)[:, None] - (H - 1) / 2) / f
    points = torch.stack([u * depth, v * depth, depth], dim=-1)  # [T, H, W, 3]
    mask = torch.rand(T, H, W, generator=g) > 0.3
    mask[1] = True  # a frame without invalid pixels
    if all_invalid_frame:
        mask[2] = False  # a frame without valid pixels
    return points, mask


class _Prior:
    def __init__(self, points, mask):
        self.points, self.mask = points, mask
        self.i = 0

    def __call__(self, frames):
        n = frames.shape[0]
        out = self.points[self.i : self.i + n], self.mask[self.i : self.i + n]
        self.i += n
        return out


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_released_produce_priors_exactly(seed):
    points, mask = random_prior(seed=seed)
    ref = ReleasedPipeline.__new__(ReleasedPipeline)
    d, m, pm, im = ref.produce_priors(_Prior(points.clone(), mask), torch.zeros(len(points), 3, 12, 16), chunk_size=2)
    # chunked application with whole-video statistics == the released whole-video tensors, bit for bit
    stats = prior_stats_whole(points, mask)
    chunks = [apply_prior_stats(points[i : i + 2], mask[i : i + 2], stats) for i in range(0, len(points), 2)]
    assert torch.equal(torch.cat([c.disparity for c in chunks]), d)
    assert torch.equal(torch.cat([c.mask for c in chunks]), m)
    assert torch.equal(torch.cat([c.log_z for c in chunks]), pm[:, 2])
    assert torch.equal(torch.cat([c.intrinsic for c in chunks]), im)
    maps = postprocess_prior(points, mask)
    assert torch.equal(maps.residual_input()[:, 1], pm[:, 2])
    assert torch.equal(maps.imap, torch.norm(im[:, 2:4], p=2, dim=1))
    assert float(maps.disparity.min()) >= -1 and float(maps.disparity.max()) <= 1


def test_robust_min_max_is_released():
    g = torch.Generator().manual_seed(3)
    x = torch.rand(4, 9, 11, generator=g)
    x[0, :5] = 0
    assert robust_min_max(x) == released_robust_min_max(x)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_streamed_statistics(seed):
    points, mask = random_prior(T=7, seed=seed)
    whole = prior_stats_whole(points, mask)
    acc = PriorStatsAccumulator()
    for i in range(0, 7, 3):  # chunks of 3, 3, 1
        acc.update(points[i : i + 3], mask[i : i + 3])
    # the order statistics give exactly the released quantiles for a given normalisation
    assert acc.disparity_range(whole.norm) == (whole.dmin, whole.dmax)
    streamed = acc.result()
    torch.testing.assert_close(streamed.norm, whole.norm, rtol=1e-6, atol=0)
    assert streamed.dmin == pytest.approx(whole.dmin, rel=1e-5)
    assert streamed.dmax == pytest.approx(whole.dmax, rel=1e-5)


def test_streamed_statistics_with_ties_and_clamped_depths():
    T, H, W = 3, 10, 10
    points = torch.ones(T, H, W, 3)
    points[..., 2] = torch.tensor([0.5, 1.0, 2.0])[:, None, None]  # constant per frame: all ties
    points[1, :4, :, 2] = 1e-6  # clamped to 1e-3 after normalisation
    mask = torch.ones(T, H, W, dtype=torch.bool)
    mask[0, :, :7] = False  # more invalid pixels than the 99% quantile index leaves
    whole = prior_stats_whole(points, mask)
    acc = PriorStatsAccumulator()
    acc.update(points, mask)
    assert acc.disparity_range(whole.norm) == (whole.dmin, whole.dmax)


def test_intrinsic_map_recovers_pinhole_focal():
    points, _ = ContentPrior()(smooth_video(2, 24, 32))
    xy = points[..., :2] / points[..., 2:3]
    intr = intrinsic_map_from_xy(xy)  # [T, H, W, 4]
    _, nf = nf_from_points(xy)
    torch.testing.assert_close(intr[:, 0, 0, 2:], nf, rtol=1e-5, atol=1e-6)
    assert torch.equal(intr[:, :1, :1], intr[:, -1:, -1:])  # constant maps
    with pytest.raises(ValueError, match="even"):
        intrinsic_map_from_xy(xy[:, :23])


def test_resize_prior_maps_depth_space():
    points, mask = random_prior(T=2, all_invalid_frame=False)
    maps = postprocess_prior(points, mask)
    small = resize_prior_maps(maps, 24, 32)
    assert small.disparity.shape == (2, 24, 32) and small.intrinsic.shape == (2, 4, 24, 32)
    expect = F.interpolate(maps.log_z[:, None].exp(), (24, 32), mode="bilinear", align_corners=False).log()[:, 0]
    torch.testing.assert_close(small.log_z, expect)
    # the mask is blended, not thresholded
    assert ((small.mask > -1) & (small.mask < 1)).any()


def test_sanitize_prior_counts_nonfinite():
    points, mask = random_prior(T=2, all_invalid_frame=False)
    points[0, 0, 0, 2] = float("nan")
    points[1, 1, 1, 0] = float("inf")
    p, m, n = sanitize_prior(points, mask)
    assert n == 2 and torch.isfinite(p).all() and not m[0, 0, 0] and not m[1, 1, 1]
