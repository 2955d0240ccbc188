"""Colour-mapped disparity video of a point-map sequence (the released app's ``disp.mp4``).

As the released ``pmap_to_disp``: disparity ``1 / (z + 1e-4)`` over every pixel, normalised with the video's
robust range (min over frames of each frame's 1 % ``'nearest'`` quantile, max over frames of the 99 % one),
``(d - min) / (max - min + 1e-4)`` clamped to [0, 1], colour index ``floor(255 d)`` through an inferno colour
map (OpenCV's ``COLORMAP_INFERNO``), invalid pixels black. Frames are processed in chunks, so the range takes
one pass over the depths and the video a second. Non-finite depths (NaN, inf) are left out of the range (the
released code turns the whole video NaN) and drawn black.

The mp4 is H.264 (``libx264``, ``yuv420p``) through imageio-ffmpeg like the released app's ``imageio.mimsave``,
so browsers and notebooks play it; an odd width or height gets one more column or row, a copy of the last
(H.264 4:2:0 needs even sizes; the point-map pixels keep their place). The file is written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import imageio
import numpy as np
import torch

__all__ = ["colorize_disparity", "disparity_range", "write_disparity_video"]

log = logging.getLogger(__name__)


def _frame_range(z: torch.Tensor, quantile: float = 0.99) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame ``(lo [n], hi [n])`` quantiles of the finite disparities of depth ``z [n, H, W]`` (NaN for a
    frame without any)."""
    disp = (1.0 / (z + 1e-4)).flatten(1)  # [n, H*W]
    disp = torch.where(torch.isfinite(disp), disp, torch.nan)
    lo = torch.nanquantile(disp, 1 - quantile, dim=1, interpolation="nearest")
    hi = torch.nanquantile(disp, quantile, dim=1, interpolation="nearest")
    return lo, hi


def disparity_range(depth_chunks: Iterator[torch.Tensor]) -> tuple[float, float]:
    """Robust ``(min, max)`` of ``1 / (z + 1e-4)`` over chunks of depth ``[n, H, W]`` (finite values only;
    ``(0, 1)`` with a warning when there is none)."""
    lo, hi = float("inf"), float("-inf")
    for z in depth_chunks:
        a, b = _frame_range(z.float())
        ok = ~(a.isnan() | b.isnan())
        if ok.any():
            lo, hi = min(lo, float(a[ok].min())), max(hi, float(b[ok].max()))
    if lo > hi:
        log.warning("no finite depth in any frame: disparity colours use the range (0, 1)")
        return 0.0, 1.0
    return lo, hi


def colorize_disparity(z: torch.Tensor, mask: torch.Tensor, dmin: float, dmax: float) -> np.ndarray:
    """Depth ``[n, H, W]`` and mask ``[n, H, W]`` -> RGB uint8 ``[n, H, W, 3]`` (black where the mask is False or
    the disparity is not finite)."""
    disp = 1.0 / (z.float() + 1e-4)  # [n, H, W]
    d = ((disp - dmin) / (dmax - dmin + 1e-4)).clamp(0, 1)
    finite = torch.isfinite(disp)
    idx = (torch.where(finite, d, 0.0) * 255).long().clamp(0, 255).to(torch.uint8).numpy()  # [n, H, W]
    out = np.empty((*idx.shape, 3), dtype=np.uint8)
    for i in range(idx.shape[0]):
        out[i] = cv2.cvtColor(cv2.applyColorMap(idx[i], cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    out[~(mask.bool() & finite).numpy()] = 0
    return out


class _Mp4:
    """Append RGB uint8 frames ``[H, W, 3]`` to an H.264 mp4 (imageio-ffmpeg)."""

    def __init__(self, path: Path, fps: float, height: int, width: int):
        self.size = (height + height % 2, width + width % 2)  # H.264 4:2:0: even sizes
        self._ff = imageio.get_writer(str(path), format="FFMPEG", fps=float(fps), codec="libx264",
                                      pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error")

    def write(self, rgb: np.ndarray) -> None:
        H, W = self.size
        if rgb.shape[:2] != (H, W):
            rgb = np.pad(rgb, ((0, H - rgb.shape[0]), (0, W - rgb.shape[1]), (0, 0)), mode="edge")  # [H, W, 3]
        self._ff.append_data(rgb)

    def close(self) -> None:
        self._ff.close()


def write_disparity_video(
    path: str | Path,
    chunks: Callable[[], Iterator[tuple[torch.Tensor, torch.Tensor]]],
    fps: float = 24.0,
) -> Path:
    """Write an mp4 at ``fps`` frames per second from ``chunks()``, a re-iterable source of
    ``(depth [n, H, W], mask [n, H, W])`` chunks. On an error no file is left at ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dmin, dmax = disparity_range(z for z, _ in chunks())
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    writer = None
    try:
        for z, m in chunks():
            rgb = colorize_disparity(z, m, dmin, dmax)
            if writer is None:
                writer = _Mp4(tmp, fps, *rgb.shape[1:3])
            for frame in rgb:
                writer.write(frame)
        if writer is None:
            raise ValueError(f"{path}: no frame to write")
        writer.close()
        writer = None
        tmp.replace(path)
    finally:
        if writer is not None:
            try:
                writer.close()
            except Exception:  # the original error matters, not the broken stream's
                pass
        tmp.unlink(missing_ok=True)
    return path
