"""TensorBoard visuals of the UNet stages: the shared point-map visualiser plus a disparity video.

:class:`UNetVisualizer` logs what :class:`gcrafter.tasks.visualize.PointMapVisualizer` logs (per-frame grids
``RGB | GT disparity | predicted disparity | mask`` and the first frame's point cloud) and, when ``moviepy`` is
installed (TensorBoard's ``add_video`` needs it), the whole validation clip as a video ``GT | predicted``
disparity (``<tag>/disparity_video``). Without moviepy the frame grids are the record; a one-time log line says so.
"""

from __future__ import annotations

import importlib.util
import logging

import torch

from .visualize import PointMapVisualizer, disparity_image

__all__ = ["UNetVisualizer", "disparity_video"]

log = logging.getLogger(__name__)


def disparity_video(visuals: dict[str, torch.Tensor]) -> torch.Tensor:
    """``[1, T, 3, H, 2W]`` float in [0, 1]: GT | predicted disparity, normalised over the whole clip."""
    gt = disparity_image(visuals["gt_points"], visuals["gt_mask"])  # [T, H, W]
    pred = disparity_image(visuals["pred_points"], visuals["pred_mask"], visuals["gt_mask"])  # [T, H, W]
    frames = torch.cat([gt, pred], dim=-1)[:, None].expand(-1, 3, -1, -1)  # [T, 3, H, 2W]
    return frames[None].float()


class UNetVisualizer(PointMapVisualizer):
    """:class:`PointMapVisualizer` + a disparity video of the clip (``fps`` frames per second) when possible."""

    def __init__(self, *args, fps: int = 8, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.fps = int(fps)
        self.video = importlib.util.find_spec("moviepy") is not None
        self._said = False

    def log_extra(self, writer, visuals: dict[str, torch.Tensor], step: int) -> None:
        if not self.video:
            if not self._said:
                log.info("UNetVisualizer: moviepy is not installed; disparity is logged as frame grids only")
                self._said = True
            return
        writer.add_video(f"{self.tag}/disparity_video", disparity_video(visuals), global_step=step, fps=self.fps)
