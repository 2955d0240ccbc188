"""Frame sources read chunk by chunk: an in-memory tensor, a video file (cv2, streaming) or a frame folder.

Every source yields float32 RGB chunks ``[n, 3, H, W]`` in [0, 1] in frame order, as many times as asked
(a long video is read once per pass), after ``process_stride`` (keep every k-th frame) and
``process_length`` (keep the first N kept frames, -1 = all), as the released ``run.py``. ``count()`` is exact.
Decoded chunks keep the memory layout of the released ``run.py`` (``[n, H, W, 3]`` frames permuted to
``[n, 3, H, W]``): the resampling kernels round differently for other layouts.
"""

from __future__ import annotations

import logging
import re
from abc import ABC, abstractmethod
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import torch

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

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class InputError(ValueError):
    """A bad input (file, frames, flag); the message names it and what was expected."""


def _to_tensor(rgb: list[np.ndarray]) -> torch.Tensor:
    arr = np.stack(rgb)  # [n, H, W, 3] uint8
    return torch.from_numpy(arr).permute(0, 3, 1, 2).float() / 255.0  # [n, 3, H, W]


class FrameSource(ABC):
    """Base: ``name``, ``height``, ``width``, ``fps``, ``count()`` and ``chunks(size)``."""

    name: str = "video"
    height: int = 0
    width: int = 0
    fps: float = 24.0

    @abstractmethod
    def count(self) -> int:
        """Exact number of frames after stride and length."""

    @abstractmethod
    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        """Float RGB chunks ``[n, 3, H, W]`` in [0, 1], ``n <= size``, in frame order (one pass)."""

    def frames_at(self, indices: list[int]) -> dict[int, torch.Tensor]:
        """Frames ``[3, H, W]`` of the given (kept-frame) indices, read in one pass."""
        want = set(indices)
        out: dict[int, torch.Tensor] = {}
        start = 0
        for chunk in self.chunks(16):
            for j in range(chunk.shape[0]):
                if start + j in want:
                    out[start + j] = chunk[j]
            start += chunk.shape[0]
            if len(out) == len(want):
                break
        return out


class TensorSource(FrameSource):
    """Frames already in memory: ``[T, 3, H, W]`` float in [0, 1]."""

    def __init__(self, frames: torch.Tensor, name: str = "video", fps: float = 24.0):
        if frames.dim() != 4 or frames.shape[1] != 3:
            raise InputError(f"frames must be [T, 3, H, W] in [0, 1], got shape {tuple(frames.shape)}")
        if frames.shape[0] == 0:
            raise InputError("frames: zero frames")
        self.frames = frames
        self.name, self.fps = name, fps
        self.height, self.width = int(frames.shape[2]), int(frames.shape[3])

    def count(self) -> int:
        return int(self.frames.shape[0])

    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        for i in range(0, self.count(), size):
            yield self.frames[i : i + size].float()


class _KeepRule:
    def __init__(self, stride: int, length: int):
        if stride < 1:
            raise InputError(f"--process-stride must be >= 1, got {stride}")
        if length == 0 or length < -1:
            raise InputError(f"--process-length must be -1 (all) or >= 1, got {length}")
        self.stride, self.length = stride, length

    def kept(self, n_raw: int) -> int:
        n = (n_raw + self.stride - 1) // self.stride
        return n if self.length < 0 else min(n, self.length)


class VideoFileSource(FrameSource):
    """A video file read with ``cv2.VideoCapture`` (BGR -> RGB), one pass per :meth:`chunks` call."""

    def __init__(self, path: str | Path, process_stride: int = 1, process_length: int = -1):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such video file")
        self.rule = _KeepRule(process_stride, process_length)
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise InputError(f"{self.path}: cannot open the video (unreadable or unsupported format)")
            ok, frame = cap.read()
            if not ok or frame is None:
                raise InputError(f"{self.path}: no frame could be decoded (empty or corrupt video)")
            self.height, self.width = int(frame.shape[0]), int(frame.shape[1])
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if fps and fps > 0 else 24.0
        finally:
            cap.release()
        self.name = self.path.stem
        self._count: int | None = None

    def _raw_frames(self) -> Iterator[np.ndarray]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = kept = 0
            while True:
                if self.rule.length > 0 and kept >= self.rule.length:
                    return
                ok, frame = cap.read()
                if not ok or frame is None:
                    return
                if i % self.rule.stride == 0:
                    if frame.shape[:2] != (self.height, self.width):
                        raise InputError(f"{self.path}: frame {i} is {frame.shape[1]}x{frame.shape[0]}, "
                                         f"expected {self.width}x{self.height}")
                    kept += 1
                    yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                i += 1
        finally:
            cap.release()

    def count(self) -> int:
        if self._count is None:
            cap = cv2.VideoCapture(str(self.path))
            n = 0
            try:
                while cap.grab():
                    n += 1
            finally:
                cap.release()
            self._count = self.rule.kept(n)
            if self._count == 0:
                raise InputError(f"{self.path}: zero frames")
        return self._count

    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        expected = self.count()
        buf: list[np.ndarray] = []
        n = 0
        for rgb in self._raw_frames():
            buf.append(rgb)
            n += 1
            if len(buf) == size:
                yield _to_tensor(buf)
                buf = []
        if buf:
            yield _to_tensor(buf)
        if n != expected:
            raise InputError(f"{self.path}: decoded {n} frames on this pass, {expected} on the first (corrupt video?)")


def _natural_key(p: Path) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


class FrameFolderSource(FrameSource):
    """A folder of image files (``IMAGE_SUFFIXES``), in natural name order, all of one size."""

    def __init__(self, path: str | Path, process_stride: int = 1, process_length: int = -1):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such folder")
        rule = _KeepRule(process_stride, process_length)
        files = sorted((p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
        files = files[:: rule.stride]
        if rule.length > 0:
            files = files[: rule.length]
        if not files:
            raise InputError(f"{self.path}: zero frames (no {'/'.join(IMAGE_SUFFIXES)} files)")
        self.files = files
        first = self._read(files[0])
        self.height, self.width = int(first.shape[0]), int(first.shape[1])
        self.name = self.path.name
        self.fps = 24.0

    def _read(self, f: Path) -> np.ndarray:
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{f}: cannot decode the image")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def count(self) -> int:
        return len(self.files)

    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        for i in range(0, len(self.files), size):
            imgs = []
            for f in self.files[i : i + size]:
                img = self._read(f)
                if img.shape[:2] != (self.height, self.width):
                    raise InputError(f"{f}: image is {img.shape[1]}x{img.shape[0]}, expected "
                                     f"{self.width}x{self.height} like {self.files[0].name}")
                imgs.append(img)
            yield _to_tensor(imgs)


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


def open_source(path: str | Path, process_stride: int = 1, process_length: int = -1) -> FrameSource:
    """A :class:`VideoFileSource` for a video file, a :class:`FrameFolderSource` for a folder."""
    p = Path(path)
    if p.is_dir():
        return FrameFolderSource(p, process_stride, process_length)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        log.warning("%s: unexpected suffix %r (expected one of %s); trying to decode it anyway", p, p.suffix,
                    ", ".join(VIDEO_SUFFIXES))
    return VideoFileSource(p, process_stride, process_length)
