"""The released ground-truth conventions shared by every benchmark builder, and the builder interface.

GeometryCrafter's ``evaluation/preprocess/gen_*_video.py`` all do, per frame: mark invalid pixels, set their
depth to ``1e-5`` and their disparity to 0, trim odd sizes to even (centred, principal point shifted), and
unproject the depth with integer pixel coordinates (``X = (u - cx) z / fx``, ``Y = (v - cy) z / fy``,
``Z = z``, float32); then, per clip, a centre crop that needs no intrinsics update because the point map
was computed before it. A builder reads one dataset's raw layout and yields :class:`GTFrame` records in
that state (before the even trim, which builders apply themselves where the release does); the writer
(:mod:`data_prep.benchmarks.writer`) does the rest.
"""

from __future__ import annotations

import argparse
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from data_prep.readers.base import LayoutError
from gcrafter.geometry import depth_to_points

__all__ = [
    "DEPTH_EPS",
    "BenchmarkBuilder",
    "Clip",
    "GTFrame",
    "center_crop_box",
    "even_trim",
    "fill_invalid",
    "frame_points",
]

DEPTH_EPS = 1e-5  # depth written at invalid pixels before unprojection (released value)


@dataclass
class GTFrame:
    """One ground-truth frame in the released pre-crop state.

    ``rgb`` uint8 ``[H, W, 3]``; ``depth`` float ``[H, W]`` planar z, ``DEPTH_EPS`` where invalid;
    ``disparity`` float ``[H, W]`` as stored (``1/z`` for most datasets), 0 where invalid; ``valid`` bool
    ``[H, W]``; ``K = (fx, fy, cx, cy)`` in pixels of this frame; ``source`` names the file for messages.
    """

    rgb: np.ndarray
    depth: np.ndarray
    disparity: np.ndarray
    valid: np.ndarray
    K: tuple[float, float, float, float]
    source: str = ""


@dataclass
class Clip:
    """One output clip: ``<seq>/<start:05d>_<end:05d>_{rgb.mp4,data.hdf5}``; ``items`` are reader-private."""

    seq: str
    items: list = field(default_factory=list)
    start: int = 0

    @property
    def end(self) -> int:
        return self.start + len(self.items)

    @property
    def stem(self) -> str:
        return f"{self.seq}/{self.start:05d}_{self.end:05d}"

    @property
    def video(self) -> str:
        return f"{self.stem}_rgb.mp4"

    @property
    def data(self) -> str:
        return f"{self.stem}_data.hdf5"


def fill_invalid(depth: np.ndarray, invalid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Released convention: ``(depth, disparity, valid)`` with ``depth = 1e-5`` and ``disparity = 0`` where invalid.

    Non-finite depths are treated as invalid too (the release would carry NaN into the metrics). The
    dtype of ``depth`` is kept (float64 for PNG-decoded depth, float32 for float files), as released.
    """
    invalid = np.asarray(invalid, dtype=bool) | ~np.isfinite(depth)
    depth = np.array(depth, copy=True)
    depth[invalid] = DEPTH_EPS
    disparity = 1.0 / depth
    disparity[invalid] = 0.0
    return depth, disparity, ~invalid


def even_trim(frame: GTFrame) -> GTFrame:
    """Trim odd heights/widths to even, centred (``x0 = (W - W2) // 2``), shifting ``cx, cy`` (released)."""
    h, w = frame.depth.shape
    if h % 2 == 0 and w % 2 == 0:
        return frame
    h2, w2 = h // 2 * 2, w // 2 * 2
    x0, y0 = (w - w2) // 2, (h - h2) // 2
    sl = (slice(y0, y0 + h2), slice(x0, x0 + w2))
    fx, fy, cx, cy = frame.K
    return GTFrame(
        frame.rgb[sl], frame.depth[sl], frame.disparity[sl], frame.valid[sl], (fx, fy, cx - x0, cy - y0), frame.source
    )


def frame_points(frame: GTFrame) -> np.ndarray:
    """Point map float32 ``[H, W, 3]`` of a frame (float32 unprojection with integer pixel coordinates)."""
    depth = torch.from_numpy(np.ascontiguousarray(frame.depth, dtype=np.float32))  # [H, W]
    K = torch.tensor([float(k) for k in frame.K], dtype=torch.float32)  # [4]
    return depth_to_points(depth, K).numpy()  # [H, W, 3]


def center_crop_box(height: int, width: int, size: tuple[int, int] | None) -> tuple[slice, slice]:
    """Row/column slices of the released centre crop to ``size = (h, w)``; a dimension already <= size is kept."""
    if size is None:
        return slice(0, height), slice(0, width)
    ch, cw = size
    top = (height - ch) // 2 if height > ch else 0
    left = (width - cw) // 2 if width > cw else 0
    return slice(top, min(height, top + ch)), slice(left, min(width, left + cw))


class BenchmarkBuilder(ABC):
    """One benchmark's raw layout -> clips of :class:`GTFrame`.

    Subclasses set ``name``, ``layout`` (quoted in :class:`LayoutError`), ``crop`` (final centre crop
    ``(h, w)`` or None), ``video_quality`` and ``macro_block_size`` (imageio's, as released), and implement
    :meth:`check_layout`, :meth:`clips` and :meth:`load_frame`. Dataset-specific command-line flags come
    from :meth:`add_arguments` / :meth:`options_from_args`.
    """

    name: str = ""
    layout: str = ""
    crop: tuple[int, int] | None = None
    video_quality: int = 9
    macro_block_size: int | None = 1

    def __init__(self, root: str | Path, **options) -> None:
        self.root = Path(root)
        self.options = options

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Add this benchmark's own flags (prefixed with its name) to ``parser``; none by default."""
        return None

    @classmethod
    def options_from_args(cls, args: argparse.Namespace) -> dict:
        """Keyword options for ``__init__`` from parsed flags."""
        return {}

    def require(self, *paths: Path) -> None:
        """Raise :class:`LayoutError` naming the layout and the first missing path."""
        for p in paths:
            if not Path(p).exists():
                raise LayoutError(f"{self.name}: expected layout {self.layout!r} under {self.root}; missing: {p}")

    def describe(self) -> dict:
        """JSON-able description of the build (recorded next to the output)."""
        return {"name": self.name, "root": str(self.root), "crop": self.crop, "options": self.options}

    @abstractmethod
    def check_layout(self) -> None:
        """Raise :class:`LayoutError` if ``root`` does not hold this dataset's layout."""

    @abstractmethod
    def clips(self) -> list[Clip]:
        """The clips of the benchmark in output order (the order of ``filename_list.txt``)."""

    @abstractmethod
    def load_frame(self, clip: Clip, item) -> GTFrame:
        """One frame of ``clip`` in the released pre-crop state; raise ``CorruptFrame`` naming the file."""
