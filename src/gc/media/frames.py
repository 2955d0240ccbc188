"""The frame reader: video files (OpenCV ``VideoCapture``), frame folders, in-memory tensors.

Every source yields float32 RGB chunks ``[n, 3, H, W]`` in [0, 1] in frame order, as many times as asked
(a long video is read once per pass), after ``process_stride`` (keep every k-th frame) and
``process_length`` (keep the first N kept frames, -1 = all), as the released ``run.py``. ``count()`` is exact.
Decoded chunks keep the memory layout of the released ``run.py`` (``[n, H, W, 3]`` frames permuted to
``[n, 3, H, W]``): the resampling kernels round differently for other layouts.

Inputs are checked for what they claim before any frame is used:

- a video must decode as many frames as its header announces (``CAP_PROP_FRAME_COUNT``; a cut file whose
  index sits at the front decodes only its first part), unless every frame that ``process_length`` asks for
  decodes. A shortfall is an :class:`InputError`; with ``allow_short=True`` a warning naming the missing
  frame range, and the decoded frames are used.
- every image of a frame folder must be complete (:mod:`gcrafter.media.integrity`: a JPEG without its end
  marker, a PNG with a bad CRC or no IEND), checked for every file when the source opens. With
  ``allow_corrupt=True`` a warning per file, and what the decoder makes of it is used.

Frame folders are read in natural name order (``frame_2`` before ``frame_10``).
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

from .integrity import check_image_file

__all__ = [
    "IMAGE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "FrameFolderSource",
    "FrameSource",
    "InputError",
    "TensorSource",
    "VideoFileSource",
    "check_images",
    "image_files",
    "open_source",
    "read_frames",
    "read_image",
]

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class InputError(ValueError):
    """A bad input (file, frames, flag); the message names it and what was expected."""


def _to_tensor(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0  # [n, H, W, 3] uint8 -> [n, 3, H, W]


class FrameSource(ABC):
    """Base: ``name``, ``height``, ``width``, ``fps`` (frames per second of the kept frames), ``count()`` and
    ``chunks(size)``."""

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


class _DecodedSource(FrameSource):
    """A source that decodes uint8 RGB frames ``[H, W, 3]`` (``uint8_frames``); chunks are built from them."""

    @abstractmethod
    def uint8_frames(self) -> Iterator[np.ndarray]:
        """The kept frames as uint8 RGB ``[H, W, 3]``, in order (one pass)."""

    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        buf: list[np.ndarray] = []
        for rgb in self.uint8_frames():
            buf.append(rgb)
            if len(buf) == size:
                yield _to_tensor(np.stack(buf))
                buf = []
        if buf:
            yield _to_tensor(np.stack(buf))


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


class VideoFileSource(_DecodedSource):
    """A video file read with ``cv2.VideoCapture`` (BGR -> RGB), one pass per :meth:`chunks` call.

    ``allow_short``: a video that decodes fewer frames than its header announces is used with a warning
    instead of refused.
    """

    def __init__(self, path: str | Path, process_stride: int = 1, process_length: int = -1,
                 allow_short: bool = False):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such video file")
        self.rule = _KeepRule(process_stride, process_length)
        self.allow_short = allow_short
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise InputError(f"{self.path}: cannot open the video (unreadable or unsupported format)")
            ok, frame = cap.read()
            if not ok or frame is None:
                raise InputError(f"{self.path}: no frame could be decoded (empty or corrupt video)")
            self.height, self.width = int(frame.shape[0]), int(frame.shape[1])
            fps = cap.get(cv2.CAP_PROP_FPS)  # of the file's frames; ``self.fps`` is of the kept ones
            self.fps = (float(fps) if fps and fps > 0 else 24.0) / self.rule.stride
            header = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            self.header_frames = int(header) if header and header > 0 else None  # None: not announced
        finally:
            cap.release()
        self.name = self.path.stem
        self._count: int | None = None

    def uint8_frames(self) -> Iterator[np.ndarray]:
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

    def _check_header(self, decoded: int) -> None:
        claimed, rule = self.header_frames, self.rule
        if claimed is None or decoded >= claimed:
            return
        if rule.length > 0 and (rule.length - 1) * rule.stride < decoded:
            return  # every frame asked for (--process-length) decodes; the missing ones are not used
        missing = f"frames {decoded}-{claimed - 1} of {claimed} are missing"
        if not self.allow_short:
            raise InputError(f"{self.path}: decodes {decoded} frames, its header announces {claimed} ({missing}: "
                             "truncated or damaged file); pass --allow-short-video to use the decoded frames")
        log.warning("%s: decodes %d frames, its header announces %d (%s); using the %d decoded frames "
                    "(--allow-short-video)", self.path, decoded, claimed, missing, decoded)

    def count(self) -> int:
        if self._count is None:
            cap = cv2.VideoCapture(str(self.path))
            n = 0
            try:
                while cap.grab():
                    n += 1
            finally:
                cap.release()
            self._check_header(n)
            self._count = self.rule.kept(n)
            if self._count == 0:
                raise InputError(f"{self.path}: zero frames")
        return self._count

    def chunks(self, size: int) -> Iterator[torch.Tensor]:
        expected = self.count()
        n = 0
        for chunk in super().chunks(size):
            n += chunk.shape[0]
            yield chunk
        if n != expected:
            raise InputError(f"{self.path}: decoded {n} frames on this pass, {expected} on the first (corrupt video?)")


def _natural_key(p: Path) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def image_files(folder: str | Path) -> list[Path]:
    """The image files (``IMAGE_SUFFIXES``) of ``folder`` in natural name order; :class:`InputError` if none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural_key)
    if not files:
        raise InputError(f"{folder}: zero frames (the folder holds no images: {', '.join(IMAGE_SUFFIXES)})")
    return files


def read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """``cv2.imread(path, flags)``; :class:`InputError` naming the file when it cannot be decoded."""
    img = cv2.imread(str(path), flags)
    if img is None:
        raise InputError(f"{path}: cannot decode the image")
    return img


def check_images(files: list[Path], allow_corrupt: bool = False) -> None:
    """Refuse (:class:`InputError` naming the first) or, with ``allow_corrupt``, warn about incomplete images."""
    bad = [(f, r) for f in files if (r := check_image_file(f)) is not None]
    if not bad:
        return
    f, reason = bad[0]
    more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
    if not allow_corrupt:
        raise InputError(f"{f}: corrupt image ({reason}){more}; pass --allow-corrupt-frames to use what decodes")
    for f, reason in bad:
        log.warning("%s: corrupt image (%s); used as decoded (--allow-corrupt-frames)", f, reason)


class FrameFolderSource(_DecodedSource):
    """A folder of image files (``IMAGE_SUFFIXES``), in natural name order, all of one size.

    Every kept file is checked for completeness when the source opens (``allow_corrupt``: warn instead).
    """

    def __init__(self, path: str | Path, process_stride: int = 1, process_length: int = -1,
                 allow_corrupt: bool = False):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such folder")
        rule = _KeepRule(process_stride, process_length)
        files = image_files(self.path)[:: rule.stride]
        if rule.length > 0:
            files = files[: rule.length]
        check_images(files, allow_corrupt)
        self.files = files
        first = self._read(files[0])
        self.height, self.width = int(first.shape[0]), int(first.shape[1])
        self.name = self.path.name
        self.fps = 24.0

    @staticmethod
    def _read(f: Path) -> np.ndarray:
        return cv2.cvtColor(read_image(f, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    def count(self) -> int:
        return len(self.files)

    def uint8_frames(self) -> Iterator[np.ndarray]:
        for f in self.files:
            img = self._read(f)
            if img.shape[:2] != (self.height, self.width):
                raise InputError(f"{f}: image is {img.shape[1]}x{img.shape[0]}, expected "
                                 f"{self.width}x{self.height} like {self.files[0].name}")
            yield img


def open_source(path: str | Path, process_stride: int = 1, process_length: int = -1, *,
                allow_short: bool = False, allow_corrupt: bool = False) -> FrameSource:
    """A :class:`VideoFileSource` for a video file, a :class:`FrameFolderSource` for a folder."""
    p = Path(path)
    if p.is_dir():
        return FrameFolderSource(p, process_stride, process_length, allow_corrupt=allow_corrupt)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        log.warning("%s: unexpected suffix %r (expected one of %s); trying to decode it anyway", p, p.suffix,
                    ", ".join(VIDEO_SUFFIXES))
    return VideoFileSource(p, process_stride, process_length, allow_short=allow_short)


def read_frames(path: str | Path, process_stride: int = 1, process_length: int = -1, *,
                allow_short: bool = False, allow_corrupt: bool = False) -> np.ndarray:
    """Every kept frame of a video file or frame folder as uint8 RGB ``[T, H, W, 3]`` (checked as above)."""
    src = open_source(path, process_stride, process_length, allow_short=allow_short, allow_corrupt=allow_corrupt)
    src.count()  # the header check before any frame is used
    return np.stack(list(src.uint8_frames()))
