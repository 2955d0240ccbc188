"""Recovery of point maps from decoder heads: resize path, focal pooling, grid, intrinsics; resolution rules."""

from __future__ import annotations

import logging

import pytest
import torch

from gcrafter.geometry import depth_to_points, ray_uv
from gcrafter.models.pmap_recovery import (
    FocalAccumulator,
    heads_to_points,
    intrinsics_from_nf,
    nf_maps,
    points_from_nf,
    pool_focal_fixed,
    pool_focal_per_frame,
    resize_decoded,
)
from gcrafter.pipeline.resize import (
    downsample_frames,
    downsampled_size,
    processing_size,
    resize_video,
    upsample_results,
)
from tests.released_reference import ReleasedPipeline, create_meshgrid


class _Heads:
    """A stand-in point-map VAE whose decode returns fixed heads (for the released decode_point_map)."""

    def __init__(self, imap, log_z, mask):
        self.heads = (imap, log_z, mask)
        self.i = 0

    def decode(self, lat, num_frames):
        n = lat.shape[0]
        out = [h[self.i : self.i + n] for h in self.heads]
        self.i += n
        return out


def _heads(T=5, h=8, w=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    imap = 0.8 + 0.2 * torch.rand(T, 1, h, w, generator=g)
    log_z = torch.randn(T, 1, h, w, generator=g)
    mask = torch.randn(T, 1, h, w, generator=g)
    mask[0] = -1.0  # a frame without valid pixels
    return imap, log_z, mask


def _ours(imap, log_z, mask, fixed, size=None, chunk=2, projection=True):
    """Our recovery chunk by chunk, as the pipeline runs it."""
    nfs, lzs, vs = [], [], []
    for i in range(0, imap.shape[0], chunk):
        im, lz, m = imap[i : i + chunk], log_z[i : i + chunk], mask[i : i + chunk]
        if size is not None:
            im, lz, m = resize_decoded(im, lz, m, *size)
        nfs.append(nf_maps(im))
        lzs.append(lz)
        vs.append(m.squeeze(1) > 0)
    nf_map, lz, valid = torch.cat(nfs), torch.cat(lzs), torch.cat(vs)
    if not projection:  # per-pixel focal maps
        return points_from_nf(nf_map, lz), valid
    if fixed:
        nf = pool_focal_fixed(nf_map, valid).expand(nf_map.shape[0], 2)
        return torch.cat([points_from_nf(nf[i : i + chunk], lz[i : i + chunk]) for i in range(0, len(lz), chunk)]), valid
    nf = torch.cat([pool_focal_per_frame(nf_map[i : i + chunk], valid[i : i + chunk]) for i in range(0, len(lz), chunk)])
    return points_from_nf(nf, lz), valid


@pytest.mark.parametrize("fixed,projection", [(True, True), (False, True), (True, False)],
                         ids=["fixed", "per-frame", "per-pixel"])
@pytest.mark.parametrize("size", [None, (20, 30)])
def test_recovery_matches_released_decode_point_map(fixed, projection, size):
    imap, log_z, mask = _heads()
    ref = ReleasedPipeline.__new__(ReleasedPipeline)
    rp, rm = ref.decode_point_map(_Heads(imap, log_z, mask), torch.zeros(5, 4, 1, 1), chunk_size=2,
                                  force_projection=projection, force_fixed_focal=fixed, need_resize=size is not None,
                                  height=size and size[0], width=size and size[1])
    pts, valid = _ours(imap, log_z, mask, fixed, size, projection=projection)
    assert torch.equal(valid, rm)
    assert torch.equal(pts, rp)


def test_ray_grid_is_the_released_kornia_grid_bit_for_bit():
    for H, W in [(4, 6), (37, 64), (576, 1024)]:
        assert torch.equal(ray_uv(H, W), create_meshgrid(H, W)[0])
        lin = torch.stack(torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")[::-1], -1)
        torch.testing.assert_close(ray_uv(H, W), lin, rtol=0, atol=1e-6)


def test_validation_recovery_is_the_released_per_frame_decode():
    imap, log_z, mask = _heads()
    ref = ReleasedPipeline.__new__(ReleasedPipeline)
    rp, rm = ref.decode_point_map(_Heads(imap, log_z, mask), torch.zeros(5, 4, 1, 1), chunk_size=5,
                                  force_projection=True, force_fixed_focal=False, need_resize=False)
    heads = torch.cat([imap, log_z, mask], dim=1)[None]  # [1, T, 3, h, w] as the decoder returns them
    pts, valid = heads_to_points(heads, "decoupled", per_frame=True)
    assert torch.equal(valid[0], rm)
    assert torch.equal(pts[0, 1:], rp[1:])  # frame 0 has no valid pixel: validation takes its plain mean instead
    fixed_pts, _ = heads_to_points(heads, "decoupled", per_frame=False)
    rp_fixed, _ = ref.decode_point_map(_Heads(imap, log_z, mask), torch.zeros(5, 4, 1, 1), chunk_size=5,
                                       force_projection=True, force_fixed_focal=True, need_resize=False)
    assert torch.equal(fixed_pts[0], rp_fixed)


def test_focal_pooling_modes():
    imap, log_z, mask = _heads(T=4)
    valid = mask.squeeze(1) > 0
    nf = nf_maps(imap)
    per = pool_focal_per_frame(nf, valid)  # [T, 2]
    fixed = pool_focal_fixed(nf, valid)  # [2]
    assert per.shape == (4, 2) and fixed.shape == (2,)
    # a frame without valid pixels pools to ~0 (released +1e-4 denominator), the others to their masked mean
    assert float(per[0].abs().max()) == 0.0
    for t in range(1, 4):
        expect = nf[t, 0][valid[t]].mean()
        torch.testing.assert_close(per[t, 0], expect, rtol=1e-3, atol=0)
    acc = FocalAccumulator()
    for i in range(0, 4, 3):
        acc.update(nf[i : i + 3], valid[i : i + 3])
    torch.testing.assert_close(acc.result(), fixed, rtol=1e-6, atol=0)
    # nfx / nfy = W / H for the decoupled representation
    torch.testing.assert_close(per[1:, 0] / per[1:, 1], torch.full((3,), 12 / 8))


def test_intrinsics_reproduce_the_point_map():
    T, H, W = 3, 10, 16
    nf = torch.tensor([[0.6, 0.4], [0.7, 0.45], [0.5, 0.3]])
    log_z = torch.randn(T, 1, H, W)
    pts = points_from_nf(nf, log_z)  # [T, H, W, 3]
    K = intrinsics_from_nf(nf, H, W)
    torch.testing.assert_close(depth_to_points(pts[..., 2], K), pts, rtol=1e-5, atol=1e-5)


def test_processing_size_rules(caplog):
    assert processing_size(576, 1024) == (576, 1024)
    with caplog.at_level(logging.INFO, logger="gcrafter.pipeline.resize"):
        assert processing_size(540, 960) == (512, 960)
    assert "multiples of 64" in caplog.text
    assert processing_size(540, 960, 448, 896) == (448, 896)
    assert processing_size(1080, 1920, max_res=1024) == (576, 1024)
    assert processing_size(100, 200, max_res=1024) == (128, 192)  # never upscaled beyond the input
    assert processing_size(20, 30) == (64, 64)
    with pytest.raises(ValueError, match="--height and --width"):
        processing_size(10, 10, height=64)
    with pytest.raises(ValueError, match="not both"):
        processing_size(10, 10, 64, 64, max_res=128)


def test_resize_helpers():
    frames = torch.rand(3, 3, 30, 45)
    assert resize_video(frames, 64, 64).shape == (3, 3, 64, 64)
    assert float(resize_video(frames, 64, 64).min()) >= 0
    assert downsampled_size(1152, 1920, 3) == (384, 640)
    assert downsample_frames(frames, 3).shape == (3, 3, 10, 15)
    assert downsample_frames(frames, 1.0) is frames
    pts = torch.rand(2, 10, 15, 3)
    mask = torch.zeros(2, 10, 15, dtype=torch.bool)
    mask[:, :, :8] = True
    up_p, up_m = upsample_results(pts, mask, 30, 45)
    assert up_p.shape == (2, 30, 45, 3) and up_m.dtype == torch.bool
    assert bool(up_m[:, :, :20].all()) and not bool(up_m[:, :, 26:].any())
