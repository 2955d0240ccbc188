"""Per-frame priors: interface shapes, flat geometry, the simulated prior, MoGe wrapper, stored form."""

from __future__ import annotations

import math
import sys
import types

import pytest
import torch

from gcrafter.models.prior_post import postprocess_prior
from gcrafter.models.priors import (
    FlatPrior,
    MoGePrior,
    PriorUnavailable,
    SyntheticPrior,
    from_stored,
    get_prior,
    prior_name,
    to_stored,
)
from tests.unet_fixtures import tiny_batch

T, H, W = 3, 16, 32


def _gt():
    b = tiny_batch(B=1, T=T, H=H, W=W)
    return b["depth"][0].float(), b["mask"][0], b["K"][0]


def test_registry():
    assert isinstance(get_prior("flat"), FlatPrior)
    assert isinstance(get_prior("synthetic", seed=1), SyntheticPrior)
    assert isinstance(get_prior("moge", checkpoint="x.pt"), MoGePrior)
    assert get_prior("none") is None and prior_name(None) == "none"
    assert prior_name(get_prior("synthetic")) == "synthetic (simulated prior)"
    with pytest.raises(ValueError, match="prior name must be one of"):
        get_prior("dust3r")


@pytest.mark.parametrize("name", ["flat", "synthetic"])
def test_interface_shapes(name):
    depth, mask, K = _gt()
    frames = torch.rand(T, 3, H, W)
    prior = get_prior(name)
    gt = {"depth": depth, "mask": mask, "K": K} if prior.needs_ground_truth else {}
    points, pmask = prior(frames, **gt)
    assert points.shape == (T, H, W, 3) and pmask.shape == (T, H, W) and pmask.dtype == torch.bool
    assert torch.isfinite(points).all() and (points[..., 2] > 0).all()


def test_flat_prior_geometry():
    points, mask = FlatPrior()(torch.rand(2, 3, H, W))
    assert mask.all()
    torch.testing.assert_close(points[..., 2], torch.ones(2, H, W))
    # 60 degree horizontal FoV: the image edges (pixel borders, half a pixel beyond the extreme centres) at +-tan(30)
    half_px = points[0, 0, 1, 0] - points[0, 0, 0, 0]
    edge = points[0, 0, -1, 0] + half_px / 2
    assert math.isclose(float(edge), math.tan(math.radians(30)), rel_tol=1e-5)
    torch.testing.assert_close(points[..., 0].mean(), torch.tensor(0.0), atol=1e-6, rtol=0)  # centred
    assert math.isclose(float(points[0, 1, 0, 0] - points[0, 0, 0, 0]), 0.0, abs_tol=1e-7)  # fronto-parallel
    with pytest.raises(ValueError, match="fov_x_deg"):
        FlatPrior(200)


def test_synthetic_prior_degrades_ground_truth_deterministically():
    depth, mask, K = _gt()
    frames = torch.rand(T, 3, H, W)
    prior = SyntheticPrior(holes=2.0, hole_size=0.15)
    p1, m1 = prior(frames, depth=depth, mask=mask, K=K, generator=torch.Generator().manual_seed(3))
    p2, m2 = prior(frames, depth=depth, mask=mask, K=K, generator=torch.Generator().manual_seed(3))
    assert torch.equal(p1, p2) and torch.equal(m1, m2)
    assert not (m1 & ~mask).any()  # invalid ground truth stays invalid
    assert m1.sum() < mask.sum()  # holes
    rel = (p1[..., 2] / depth.clamp_min(1e-6))[m1]
    assert rel.std() > 1e-3 and (rel - 1).abs().median() < 0.3  # erred (edges blurred), but close to the truth
    # the per-frame focal differs between frames (nf of the stored form)
    _, _, nf = to_stored(p1, m1)
    assert (nf[:, 0].max() - nf[:, 0].min()) > 1e-4
    with pytest.raises(ValueError, match="needs the ground truth"):
        prior(frames)


def test_moge_missing_is_a_clear_error(monkeypatch):
    for name in list(sys.modules):
        if name == "moge" or name.startswith("moge."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "moge", None)  # `import moge` fails even where it is installed
    with pytest.raises(PriorUnavailable, match=r"MoGe v1 installed locally.*pip install git\+https://github.com/microsoft/MoGe"):
        MoGePrior(checkpoint="model.pt")(torch.rand(1, 3, H, W))


def test_moge_wrapper_calls_infer_as_released(monkeypatch, tmp_path):
    calls = []

    class FakeMoGe(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(()))

        @classmethod
        def from_pretrained(cls, path):
            calls.append(("load", str(path)))
            return cls()

        def infer(self, image, resolution_level, apply_mask, force_projection):
            calls.append(("infer", image.shape[0], resolution_level, apply_mask, force_projection, image.dtype))
            n, _, h, w = image.shape
            pts = torch.ones(n, h, w, 3)
            return {"points": pts, "mask": torch.ones(n, h, w, dtype=torch.bool)}

    v1 = types.ModuleType("moge.model.v1")
    v1.MoGeModel = FakeMoGe
    monkeypatch.setitem(sys.modules, "moge", types.ModuleType("moge"))
    monkeypatch.setitem(sys.modules, "moge.model", types.ModuleType("moge.model"))
    monkeypatch.setitem(sys.modules, "moge.model.v1", v1)
    with pytest.raises(PriorUnavailable, match="prior.checkpoint"):
        MoGePrior(checkpoint=None)(torch.rand(1, 3, H, W))
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"0")
    points, mask = MoGePrior(checkpoint=str(ckpt), chunk_size=2)(torch.rand(5, 3, H, W))
    assert points.shape == (5, H, W, 3) and mask.shape == (5, H, W)
    assert calls[0] == ("load", str(ckpt))
    assert [c[1] for c in calls[1:]] == [2, 2, 1]  # chunks of chunk_size
    assert all(c[2:] == (9, False, True, torch.float32) for c in calls[1:])


def test_stored_form_gives_the_same_encoder_input():
    depth, mask, K = _gt()
    points, pmask = SyntheticPrior(seed=0)(torch.rand(T, 3, H, W), depth=depth, mask=mask, K=K)
    sdepth, smask, nf = to_stored(points, pmask)
    assert nf.shape == (T, 2) and torch.equal(smask, pmask) and (sdepth[~pmask] == 0).all()
    direct = postprocess_prior(points, pmask).residual_input()  # [T, 4, H, W]
    stored = postprocess_prior(from_stored(sdepth, smask, nf), smask).residual_input()
    torch.testing.assert_close(stored, direct, rtol=1e-4, atol=1e-4)
