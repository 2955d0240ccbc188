"""Long-video windowing and latent stitching (the released DepthCrafter/GeometryCrafter strategy).

A video of ``T`` frames is processed in windows of ``window`` frames that overlap by ``overlap``
(stride ``window - overlap``), while ``idx_start < T - overlap``; a video that fits in one window is one
window with no overlap. The diffusion variant draws one noise tensor for a window and rotates it after
each window (``cat[noise[-overlap:], noise[:stride]]``) so the overlap frames of window k+1 reuse the noise
of the last ``overlap`` frames of window k; at the first denoising step of every later window the overlap
frames are re-noised from the previous window's clean latents. After each window the overlap latents are
blended linearly, ``w = linspace(0, 1, overlap)``: ``new * w + old * (1 - w)``.

These are small pure helpers over latent sequences ``[B, T, C, h, w]`` so that the pipeline and the tests
share one implementation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["WindowPlan", "LatentStitcher", "blend_weights", "plan_windows", "renoise_overlap", "rotate_noise"]


@dataclass(frozen=True)
class WindowPlan:
    """Windows ``[(start, end), ...]`` over ``num_frames`` frames with the effective window and overlap."""

    num_frames: int
    window: int
    overlap: int
    spans: tuple[tuple[int, int], ...]

    @property
    def stride(self) -> int:
        return self.window - self.overlap

    def final_before(self, k: int) -> int:
        """Frames ``[0, n)`` whose stitched latents are final once window ``k`` has been blended in."""
        end = self.spans[k][1]
        return end if k == len(self.spans) - 1 else end - self.overlap


def plan_windows(num_frames: int, window: int = 110, overlap: int = 25) -> WindowPlan:
    """Released window loop: ``window = T, overlap = 0`` when ``T <= window``; else stride ``window - overlap``.

    Windows are ``[s, min(s + window, T))`` for ``s = 0, stride, 2 stride, ...`` while ``s < T - overlap``.
    """
    if num_frames < 1:
        raise ValueError(f"plan_windows: num_frames must be >= 1, got {num_frames}")
    if window < 1:
        raise ValueError(f"plan_windows: window must be >= 1 (--window), got {window}")
    if num_frames <= window:
        window, overlap = num_frames, 0
    if not 0 <= overlap < window:
        raise ValueError(f"plan_windows: overlap must be in [0, window) (--overlap), got {overlap} with window {window}")
    stride = window - overlap
    spans = []
    start = 0
    while start < num_frames - overlap:
        spans.append((start, min(start + window, num_frames)))
        start += stride
    return WindowPlan(num_frames, window, overlap, tuple(spans))


def blend_weights(overlap: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Blend weights of the new window ``[1, overlap, 1, 1, 1]`` = ``linspace(0, 1, overlap)``."""
    return torch.linspace(0, 1, overlap, device=device, dtype=dtype).view(1, overlap, 1, 1, 1)


def rotate_noise(noise: torch.Tensor, overlap: int, stride: int) -> torch.Tensor:
    """Noise of the next window ``[B, window, C, h, w]``: ``cat[noise[:, -overlap:], noise[:, :stride]]``.

    Kept literally as released: with ``overlap == 0`` (a single window) ``noise[:, -0:]`` is the whole tensor.
    """
    return torch.cat([noise[:, -overlap:], noise[:, :stride]], dim=1)


def renoise_overlap(
    latents: torch.Tensor, previous: torch.Tensor, init_noise_sigma: float, sigma: torch.Tensor | float
) -> torch.Tensor:
    """First-step re-noising of the overlap frames: ``previous + latents / init_noise_sigma * sigma``.

    ``latents [B, overlap, C, h, w]`` is the window's initial noise (already scaled by ``init_noise_sigma``),
    ``previous`` the previous window's stitched clean latents of the same frames.
    """
    return previous + latents / init_noise_sigma * sigma


class LatentStitcher:
    """Accumulates window outputs and hands out frames whose latents are final.

    ``add(latents [B, n, C, h, w])`` blends the first ``overlap`` frames into the tail of the previous window
    (not for the first window) and appends the rest; ``pop(n)`` removes and returns the first ``n`` pending
    frames (the caller decodes them); ``tail(k)`` is the last ``k`` pending frames (the re-noising source).
    Frames are counted globally from 0, so ``emitted + pending`` is the number of frames added so far.
    """

    def __init__(self, overlap: int):
        self.overlap = overlap
        self.pending: torch.Tensor | None = None  # [B, n, C, h, w]
        self.emitted = 0
        self._weights: torch.Tensor | None = None

    @property
    def total(self) -> int:
        return self.emitted + (0 if self.pending is None else self.pending.shape[1])

    def tail(self, k: int) -> torch.Tensor:
        if self.pending is None or self.pending.shape[1] < k:
            raise RuntimeError(f"LatentStitcher.tail: {k} frames requested, {0 if self.pending is None else self.pending.shape[1]} pending")
        return self.pending[:, self.pending.shape[1] - k :]

    def add(self, latents: torch.Tensor) -> None:
        if self.total == 0:
            self.pending = latents.clone()
            return
        ov = self.overlap
        if self.pending is None or self.pending.shape[1] < ov:
            raise RuntimeError(f"LatentStitcher.add: the previous window's last {ov} frames were already popped")
        if ov > 0:
            if self._weights is None or self._weights.device != latents.device:
                self._weights = blend_weights(ov, device=latents.device)
            n = self.pending.shape[1]
            blended = latents[:, :ov] * self._weights + self.pending[:, n - ov :] * (1 - self._weights)
            self.pending = torch.cat([self.pending[:, : n - ov], blended.to(self.pending.dtype), latents[:, ov:]], dim=1)
        else:
            self.pending = torch.cat([self.pending, latents], dim=1)

    def pop(self, n: int) -> torch.Tensor:
        """Remove and return the first ``n`` pending frames ``[B, n, C, h, w]``."""
        if self.pending is None or n > self.pending.shape[1]:
            raise RuntimeError(f"LatentStitcher.pop: {n} frames requested, fewer pending")
        out, self.pending = self.pending[:, :n], self.pending[:, n:]
        self.emitted += n
        return out
