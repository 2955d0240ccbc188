"""Each loss is zero on a perfect prediction, positive otherwise, and finite on empty masks."""

from __future__ import annotations

import pytest
import torch

from gcrafter import losses
from gcrafter.data.targets import make_targets
from gcrafter.geometry import depth_to_points
from gcrafter.models.edm import sample_log_normal_sigma


def _batch(B=2, T=3, H=16, W=32, seed=0):
    gen = torch.Generator().manual_seed(seed)
    depth = (1.0 + 4.0 * torch.rand(B, T, H, W, generator=gen))  # float32, the batch contract
    mask = torch.rand(B, T, H, W, generator=gen) > 0.2
    K = torch.tensor([30.0, 30.0, (W - 1) / 2, (H - 1) / 2]).expand(B, T, 4).clone()
    rgb = (torch.rand(B, T, 3, H, W, generator=gen) * 255).to(torch.uint8)
    return {"rgb": rgb, "depth": depth, "mask": mask, "K": K}


@pytest.mark.parametrize("representation", ["decoupled", "cuboid"])
def test_make_targets_contract(representation):
    t = make_targets(_batch(), representation)
    C = 2 if representation == "decoupled" else 3
    assert t["pmap"].shape == (2, 3, C, 16, 32)
    assert t["vae_input"].shape == (2, 3, C + 2, 16, 32)
    assert t["video"].min() >= -1 and t["video"].max() <= 1
    assert t["disp"][t["mask"]].min() >= -1 and t["disp"][~t["mask"]].eq(-1).all()
    assert set(t["vae_input"][:, :, -1].unique().tolist()) <= {-1.0, 1.0}
    assert (t["pmap"][:, :, -1][~t["mask"]] == 0).all()  # log z = 0 where invalid


def _perfect_and_perturbed(loss_fn, *tensors, mask):
    zero, _ = loss_fn(*tensors[:2], mask)
    assert zero.item() == pytest.approx(0.0, abs=1e-6)
    noisy = tensors[0] + 0.1 * torch.randn_like(tensors[0])
    pos, metrics = loss_fn(noisy, tensors[1], mask)
    assert pos.item() > 0 and all(k.startswith("train/") for k in metrics)
    empty, _ = loss_fn(noisy, tensors[1], torch.zeros_like(mask))
    assert torch.isfinite(empty) and empty.item() == 0.0


def test_recon_loss():
    t = make_targets(_batch())
    _perfect_and_perturbed(losses.recon_loss, t["pmap"], t["pmap"].clone(), mask=t["mask"])


def test_normal_loss():
    t = make_targets(_batch())
    _perfect_and_perturbed(losses.normal_loss, t["points"], t["points"].clone(), mask=t["mask"])


def test_multiscale_loss_is_shift_invariant_per_patch():
    t = make_targets(_batch())
    logz = t["pmap"][:, :, 1]
    _perfect_and_perturbed(losses.multiscale_depth_loss, logz, logz.clone(), mask=t["mask"])
    shifted, _ = losses.multiscale_depth_loss(logz + 0.7, logz, t["mask"])
    assert shifted.item() == pytest.approx(0.0, abs=1e-5)
    with pytest.raises(ValueError, match="divisible"):
        losses.multiscale_depth_loss(logz[..., :15, :], logz[..., :15, :], t["mask"][..., :15, :])


def test_mask_loss():
    mask = _batch()["mask"]
    perfect = mask.float() * 2 - 1
    loss, metrics = losses.mask_loss(perfect, mask)
    assert loss.item() == 0.0 and metrics["train/mask_acc"].item() == 1.0
    assert losses.mask_loss(torch.zeros_like(perfect), mask)[0].item() == pytest.approx(1.0)


def test_identity_loss():
    disp = make_targets(_batch())["disp"]
    decoded = disp[:, :, None].repeat(1, 1, 3, 1, 1)
    assert losses.identity_loss(decoded, disp)[0].item() == 0.0
    assert losses.identity_loss(decoded + 0.5, disp)[0].item() == pytest.approx(0.25)


def test_edm_loss_and_sigma_schedule():
    gen = torch.Generator().manual_seed(0)
    sigma = sample_log_normal_sigma(20000, generator=gen)
    assert sigma.log().mean().item() == pytest.approx(0.7, abs=0.05)
    assert sigma.log().std().item() == pytest.approx(1.6, abs=0.05)
    target = torch.randn(4, 3, 4, 8, 8)
    s = torch.tensor([0.1, 1.0, 5.0, 50.0])
    assert losses.edm_loss(target, target, s)[0].item() == 0.0
    loss, metrics = losses.edm_loss(target + 1.0, target, s)
    expected = ((s**2 + 1) / s**2).mean()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert metrics["train/mse"].item() == pytest.approx(1.0)


def test_losses_backpropagate():
    b = _batch()
    t = make_targets(b)
    pred = t["pmap"].clone().requires_grad_(True)
    loss, _ = losses.recon_loss(pred * 1.1, t["pmap"], t["mask"])
    loss.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0
    pts = depth_to_points(b["depth"].float(), b["K"]).requires_grad_(True)
    losses.normal_loss(pts * torch.linspace(0.9, 1.1, 32)[:, None], t["points"], t["mask"])[0].backward()
    assert torch.isfinite(pts.grad).all()
