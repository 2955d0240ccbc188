"""Windowing and latent stitching on synthetic latent sequences (no networks)."""

from __future__ import annotations

import pytest
import torch

from gcrafter.pipeline.stitching import (
    LatentStitcher,
    blend_weights,
    plan_windows,
    renoise_overlap,
    rotate_noise,
)


def released_stitch(outputs: list[torch.Tensor], overlap: int) -> torch.Tensor:
    """The released accumulation of window outputs into ``latents_all`` (whole sequence)."""
    latents_all = None
    w = torch.linspace(0, 1, overlap).view(1, overlap, 1, 1, 1) if overlap else None
    for lat in outputs:
        if latents_all is None:
            latents_all = lat.clone()
        else:
            if overlap > 0:
                latents_all[:, -overlap:] = lat[:, :overlap] * w + latents_all[:, -overlap:] * (1 - w)
            latents_all = torch.cat([latents_all, lat[:, overlap:]], dim=1)
    return latents_all


@pytest.mark.parametrize("T,window,overlap", [(300, 110, 25), (110, 110, 25), (50, 110, 25), (13, 6, 2), (7, 4, 2),
                                              (200, 110, 25), (9, 4, 3)])
def test_windows_cover_every_frame_once(T, window, overlap):
    plan = plan_windows(T, window, overlap)
    if T <= window:
        assert plan.spans == ((0, T),) and plan.overlap == 0 and plan.window == T
    starts = [s for s, _ in plan.spans]
    assert starts == list(range(0, starts[-1] + 1, plan.stride))
    assert plan.spans[-1][1] == T
    # each frame is produced new by exactly one window (outside the overlap of the next one)
    owner = torch.zeros(T, dtype=torch.long)
    for k, (s, e) in enumerate(plan.spans):
        first_new = s if k == 0 else s + plan.overlap
        owner[first_new:e] += 1
        assert e - s > plan.overlap  # no window is only overlap
        assert e - s <= plan.window
        if k > 0:
            assert plan.spans[k - 1][1] - s == plan.overlap  # consecutive windows overlap by exactly `overlap`
    assert bool((owner == 1).all())


def test_plan_windows_released_example():
    plan = plan_windows(300, 110, 25)
    assert plan.spans == ((0, 110), (85, 195), (170, 280), (255, 300))
    assert [plan.final_before(k) for k in range(4)] == [85, 170, 255, 300]


def test_plan_windows_rejects_bad_flags():
    with pytest.raises(ValueError, match="overlap"):
        plan_windows(300, 10, 10)
    with pytest.raises(ValueError, match="num_frames"):
        plan_windows(0, 10, 2)


def test_blend_weights_and_stitched_sequence(seeded):
    T, window, overlap = 23, 8, 3
    plan = plan_windows(T, window, overlap)
    outputs = [torch.randn(1, e - s, 4, 2, 3, generator=seeded) for s, e in plan.spans]
    expected = released_stitch(outputs, plan.overlap)
    # streaming: pop frames as soon as they are final, in arbitrary chunks
    st = LatentStitcher(plan.overlap)
    got = []
    for k, lat in enumerate(outputs):
        st.add(lat)
        n = plan.final_before(k) - st.emitted
        got.append(st.pop(n))
    assert st.total == T and st.emitted == T
    torch.testing.assert_close(torch.cat(got, dim=1), expected, rtol=0, atol=0)
    # the overlap frames of window 1 are the released linear blend
    w = blend_weights(overlap).flatten()
    torch.testing.assert_close(w, torch.tensor([0.0, 0.5, 1.0]))
    s1 = plan.spans[1][0]
    for j in range(overlap):
        blend = w[j] * outputs[1][:, j] + (1 - w[j]) * outputs[0][:, s1 + j]
        torch.testing.assert_close(expected[:, s1 + j], blend)
    # first overlap frame keeps the old window, last one takes the new one
    torch.testing.assert_close(expected[:, s1], outputs[0][:, s1])
    torch.testing.assert_close(expected[:, s1 + overlap - 1], outputs[1][:, overlap - 1])


def test_noise_rotation_shares_overlap_noise(seeded):
    window, overlap = 8, 3
    stride = window - overlap
    noise = torch.randn(1, window, 4, 2, 2, generator=seeded)
    nxt = rotate_noise(noise, overlap, stride)
    assert nxt.shape == noise.shape
    # the overlap frames of window k+1 reuse the noise of the last `overlap` frames of window k
    torch.testing.assert_close(nxt[:, :overlap], noise[:, -overlap:], rtol=0, atol=0)
    torch.testing.assert_close(nxt[:, overlap:], noise[:, :stride], rtol=0, atol=0)


def test_renoise_overlap_is_forward_noising():
    prev = torch.full((1, 2, 1, 1, 1), 3.0)
    eps = torch.tensor([1.0, -2.0]).view(1, 2, 1, 1, 1)
    sigma_max = 700.0
    init = (sigma_max**2 + 1) ** 0.5
    out = renoise_overlap(eps * init, prev, init, sigma_max)
    torch.testing.assert_close(out, prev + eps * sigma_max)


def test_stitcher_guards():
    st = LatentStitcher(2)
    st.add(torch.zeros(1, 4, 1, 1, 1))
    st.pop(3)
    with pytest.raises(RuntimeError, match="already popped"):
        st.add(torch.zeros(1, 4, 1, 1, 1))
