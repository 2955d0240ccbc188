"""The lean mode's point-map decoder: frame-local blocks frame by frame and blends in place give the default
maps, leave training (autograd) untouched, are undone completely, and lower the decoder's peak memory (counted
exactly on the meta device, where the counter sees what a real run's kernels allocate)."""

from __future__ import annotations

import copy

import pytest
import torch

from benchmarks.full_size import RELEASED_PMAP_VAE_CONFIG
from benchmarks.live_bytes import LiveBytes, fused_attention
from gcrafter.models import PointMapVAE
from gcrafter.models.tiny import TINY_PMAP_VAE
from gcrafter.pipeline.acceleration import lean_decoder, use_sdpa_attention


@pytest.fixture(scope="module")
def vae():
    torch.manual_seed(0)
    model = PointMapVAE(**TINY_PMAP_VAE).eval()
    use_sdpa_attention(model)
    return model


def _overridden(module: torch.nn.Module) -> int:
    return sum("forward" in m.__dict__ for m in module.modules())


def test_lean_decoder_gives_the_default_maps_and_is_undone(vae):
    z = torch.randn(5, 4, 8, 12, generator=torch.Generator().manual_seed(1))  # 5 frames of latents
    with torch.no_grad():
        ref = vae.decode(z, num_frames=5)
        lean_decoder(vae.decoder, True)
        assert _overridden(vae.decoder) > 0
        out = vae.decode(z, num_frames=5)
        lean_decoder(vae.decoder, False)
    assert _overridden(vae.decoder) == 0
    for a, b in zip(out, ref):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_lean_decoder_leaves_autograd_on_the_built_paths(vae):
    z = torch.randn(3, 4, 8, 8, generator=torch.Generator().manual_seed(2))
    grads = []
    for lean in (False, True):
        lean_decoder(vae.decoder, lean)
        vae.zero_grad()
        sum(o.square().mean() for o in vae.decode(z, num_frames=3)).backward()
        grads.append([p.grad.clone() for p in vae.decoder.parameters() if p.grad is not None])
    lean_decoder(vae.decoder, False)
    assert len(grads[0]) == len(grads[1]) > 0
    for a, b in zip(*grads):
        assert torch.equal(a, b)


def test_lean_decoder_lowers_the_released_decoders_peak():
    with torch.device("meta"):
        vae = PointMapVAE(**RELEASED_PMAP_VAE_CONFIG).eval()
    vae.to("meta")  # diffusers' blend factors are made on the CPU whatever the device context
    use_sdpa_attention(vae)
    z = torch.empty(8, 4, 18, 32, device="meta")  # 8 frames at 144x256
    peaks = []
    for lean in (False, True):
        lean_decoder(vae.decoder, lean)
        with torch.no_grad(), fused_attention(), LiveBytes() as m:
            vae.decode(z, num_frames=8)
        peaks.append(m.peak)
    lean_decoder(vae.decoder, False)
    assert peaks[1] <= 0.8 * peaks[0]  # 18.0 -> 13.5 GiB at 576x1024 (benchmarks/inference_cost.py)


def test_meta_counts_match_a_real_cpu_run():
    torch.manual_seed(0)
    cfg = dict(RELEASED_PMAP_VAE_CONFIG, dec_block_out_channels=[64, 64, 128, 128])
    up_blocks = PointMapVAE(**cfg).decoder.up_blocks.eval()  # convolutions, norms, blends (no attention)
    peaks = {}
    for device in ("cpu", "meta"):
        blocks = copy.deepcopy(up_blocks).to_empty(device=device) if device == "meta" else up_blocks
        x, ind = torch.randn(4, 128, 8, 16).to(device), torch.zeros(1, 4, device=device)
        for lean in (False, True):
            lean_decoder(blocks, lean)
            h = x
            with torch.no_grad(), LiveBytes() as m:
                for block in blocks:
                    h = block(h, ind)
            peaks[device, lean] = m.peak
        lean_decoder(blocks, False)
    for lean in (False, True):
        assert abs(peaks["cpu", lean] - peaks["meta", lean]) <= 64  # scalars aside, the same allocations
    assert peaks["cpu", True] < peaks["cpu", False]


def test_lean_mode_gives_back_a_training_models_checkpointed_layers(vae):
    vae.enable_gradient_checkpointing()
    wrapped = {id(m): m.__dict__["forward"] for m in vae.decoder.modules() if "forward" in m.__dict__}
    lean_decoder(vae.decoder, True)
    lean_decoder(vae.decoder, False)
    assert {id(m): m.__dict__["forward"] for m in vae.decoder.modules() if "forward" in m.__dict__} == wrapped
    vae.disable_gradient_checkpointing()
    assert _overridden(vae.decoder) == 0
