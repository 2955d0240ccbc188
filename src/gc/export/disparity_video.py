"""Colour-mapped disparity video of a point-map sequence (the released app's ``disp.mp4``).

As the released ``pmap_to_disp``: disparity ``1 / (z + 1e-4)`` over every pixel, normalised with the video's
robust range (min over frames of each frame's 1 % ``'nearest'`` quantile, max over frames of the 99 % one),
``(d - min) / (max - min + 1e-4)`` clamped to [0, 1], colour index ``floor(255 d)`` through an inferno colour
map (OpenCV's ``COLORMAP_INFERNO``), invalid pixels black. Frames are processed in chunks, so the range takes
one pass over the depths and the video a second.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import torch

__all__ = ["colorize_disparity", "disparity_range", "write_disparity_video"]

log = logging.getLogger(__name__)


def _frame_range(z: torch.Tensor, quantile: float = 0.99) -> tuple[torch.Tensor, torch.Tensor]:
    disp = (1.0 / (z + 1e-4)).flatten(1)  # [n, H*W]
    lo = torch.quantile(disp, 1 - quantile, dim=1, interpolation="nearest")
    hi = torch.quantile(disp, quantile, dim=1, interpolation="nearest")
    return lo, hi


def disparity_range(depth_chunks: Iterator[torch.Tensor]) -> tuple[float, float]:
    """Robust ``(min, max)`` of ``1 / (z + 1e-4)`` over chunks of depth ``[n, H, W]``."""
    lo, hi = float("inf"), float("-inf")
    for z in depth_chunks:
        a, b = _frame_range(z.float())
        lo, hi = min(lo, float(a.min())), max(hi, float(b.max()))
    return lo, hi


def colorize_disparity(z: torch.Tensor, mask: torch.Tensor, dmin: float, dmax: float) -> np.ndarray:
    """Depth ``[n, H, W]`` and mask -> RGB uint8 ``[n, H, W, 3]``."""
    d = ((1.0 / (z.float() + 1e-4) - dmin) / (dmax - dmin + 1e-4)).clamp(0, 1)
    idx = (d * 255).long().clamp(0, 255).to(torch.uint8).numpy()  # [n, H, W]
    out = np.empty((*idx.shape, 3), dtype=np.uint8)
    for i in range(idx.shape[0]):
        out[i] = cv2.cvtColor(cv2.applyColorMap(idx[i], cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    out[~mask.bool().numpy()] = 0
    return out


def write_disparity_video(
    path: str | Path,
    chunks: Callable[[], Iterator[tuple[torch.Tensor, torch.Tensor]]],
    fps: float = 24.0,
) -> Path:
    """Write an mp4 from ``chunks()``, a re-iterable source of ``(depth [n, H, W], mask [n, H, W])`` chunks."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dmin, dmax = disparity_range(z for z, _ in chunks())
    writer = None
    try:
        for z, m in chunks():
            rgb = colorize_disparity(z, m, dmin, dmax)
            if writer is None:
                H, W = rgb.shape[1:3]
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (W, H))
                if not writer.isOpened():
                    raise OSError(f"{path}: OpenCV cannot open an mp4 writer (mp4v codec)")
            for frame in rgb:
                writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        if writer is not None:
            writer.release()
    return path
