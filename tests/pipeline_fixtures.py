"""Inference-pipeline test fixtures: tiny released-layout components, a content-dependent prior, videos."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from gcrafter.pipeline import GeometryCrafterPipeline
from gcrafter.pipeline.tiny import write_tiny_components


@pytest.fixture(scope="session")
def tiny_dirs(tmp_path_factory) -> tuple[Path, Path]:
    """``(model_dir, svd_dir)`` of tiny random components saved with ``save_pretrained`` (both variants)."""
    return write_tiny_components(tmp_path_factory.mktemp("tiny_components"), seed=0)


@pytest.fixture(scope="session")
def determ_pipe(tiny_dirs) -> GeometryCrafterPipeline:
    return GeometryCrafterPipeline.from_pretrained(*tiny_dirs, variant="determ", device="cpu")


@pytest.fixture(scope="session")
def diff_pipe(tiny_dirs) -> GeometryCrafterPipeline:
    return GeometryCrafterPipeline.from_pretrained(*tiny_dirs, variant="diff", device="cpu")


def smooth_video(T: int, H: int, W: int, seed: int = 0) -> torch.Tensor:
    """Frames ``[T, 3, H, W]`` in [0, 1], multiples of 1/255 (like decoded uint8): smooth, slowly moving."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(1, 3, 6, 8, generator=g)
    frames = []
    for t in range(T):
        shifted = torch.roll(base, shifts=t % 8, dims=-1) * 0.8 + 0.1 * torch.rand(1, 3, 6, 8, generator=g)
        frames.append(F.interpolate(shifted, (H, W), mode="bilinear", align_corners=False))
    video = torch.cat(frames).clamp(0, 1)
    return torch.round(video * 255) / 255


class ContentPrior:
    """A deterministic stand-in for MoGe: depth from the image content, a per-frame focal, holes in the mask.

    ``prior(frames [n, 3, H, W]) -> (points [n, H, W, 3], mask [n, H, W])``; invalid where the red channel is
    bright (so frames have different numbers of invalid pixels).
    """

    def __call__(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n, _, H, W = frames.shape
        depth = 0.5 + 2.0 * frames.mean(dim=1) + torch.linspace(0, 1, H)[None, :, None]  # [n, H, W]
        f = W * (0.8 + 0.05 * frames.mean(dim=(1, 2, 3)))  # [n]
        u = (torch.arange(W, dtype=torch.float32) - (W - 1) / 2)[None, None, :] / f[:, None, None]
        v = (torch.arange(H, dtype=torch.float32) - (H - 1) / 2)[None, :, None] / f[:, None, None]
        points = torch.stack([u * depth, v * depth, depth], dim=-1)  # [n, H, W, 3]
        mask = frames[:, 0] < 0.8  # [n, H, W]
        return points, mask


def write_mp4(path: Path, frames: torch.Tensor, fps: float = 24.0) -> Path:
    """Write ``[T, 3, H, W]`` frames as an mp4 (cv2 ``mp4v``)."""
    T, _, H, W = frames.shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
    assert writer.isOpened(), "cv2 cannot write mp4"
    for t in range(T):
        rgb = (frames[t].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def read_all_frames(path: Path) -> torch.Tensor:
    """All frames of a video file as ``[T, 3, H, W]`` floats, in the memory layout of the released ``run.py``
    (``torch.tensor(frames [T, H, W, 3]).permute(0, 3, 1, 2)``, as :class:`VideoFileSource` yields them; the
    resampling kernels round differently for other layouts)."""
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    cap.release()
    return torch.from_numpy(np.stack(out)).float().div(255).permute(0, 3, 1, 2)


class CountingPrior(ContentPrior):
    """A content prior that counts the frames it was run on (``frames``)."""

    def __init__(self):
        self.frames = 0

    def __call__(self, frames):
        self.frames += frames.shape[0]
        return super().__call__(frames)
