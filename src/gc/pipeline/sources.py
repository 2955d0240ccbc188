"""Frame sources as the inference pipeline takes them: :mod:`gcrafter.media.frames` (the frame reader) plus
:class:`DownsampledSource`, the released input downsample (``--downsample-ratio``)."""

from __future__ import annotations

from collections.abc import Iterator

import torch

from gcrafter.media.frames import (
    IMAGE_SUFFIXES,
    VIDEO_SUFFIXES,
    FrameFolderSource,
    FrameSource,
    InputError,
    TensorSource,
    VideoFileSource,
    open_source,
)

from .resize import downsample_frames, downsampled_size

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "DownsampledSource",
    "FrameFolderSource",
    "FrameSource",
    "InputError",
    "TensorSource",
    "VideoFileSource",
    "open_source",
]


class DownsampledSource(FrameSource):
    """Wraps a source with the released input downsample (``downsample_ratio > 1``)."""

    def __init__(self, base: FrameSource, ratio: float):
        self.base, self.ratio = base, ratio
        self.name, self.fps = base.name, base.fps
        self.height, self.width = downsampled_size(base.height, base.width, ratio)

    def count(self) -> int:
        return self.base.count()

    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        for chunk in self.base.chunks(size):
            yield downsample_frames(chunk, self.ratio)
