"""Byte-exact readers (and fixture writers) for the benchmark datasets' native files.

Each reader follows the format's reference loader (the one GeometryCrafter's preprocessing copies):

- Sintel ``.dpt`` / ``.cam`` (``sintel_io.py``): float32 tag ``202021.25`` (the bytes ``b"PIEH"``), then
  int32 width, int32 height and float32 rows (depth), or 9 + 12 float64 (intrinsics M 3x3, extrinsics N 3x4).
- PFM (torchvision ``_read_pfm``): ``Pf``/``PF`` header, ``b"W H\\n"``, a scale whose sign gives the byte
  order (negative = little-endian, magnitude ignored), rows stored bottom-to-top.
- KITTI depth PNG (devkit ``depth_read``): uint16 / 256, 0 -> -1, and the file must have a value > 255.
- ScanNet / GMU depth PNG: uint16 millimetres / 1000.
- RGB through PIL, grayscale tiled to 3 channels, alpha dropped.

Readers raise :class:`~data_prep.readers.base.CorruptFrame` naming the file.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from PIL import Image

from data_prep.readers.base import CorruptFrame

__all__ = [
    "SINTEL_TAG",
    "read_cam",
    "read_dpt",
    "read_kitti_depth",
    "read_mm_depth",
    "read_pfm",
    "read_rgb",
    "write_cam",
    "write_dpt",
    "write_pfm",
]

SINTEL_TAG = 202021.25  # float32 of the ASCII bytes b"PIEH" (little-endian)


def _check_tag(f, path: Path) -> None:
    tag = np.fromfile(f, dtype=np.float32, count=1)
    if tag.size != 1 or tag[0] != SINTEL_TAG:
        got = tag[0] if tag.size else "end of file"
        raise CorruptFrame(f"{path}: wrong tag (expected {SINTEL_TAG} = b'PIEH', got {got}); big-endian file?")


def read_dpt(path: str | Path) -> np.ndarray:
    """Sintel depth ``.dpt`` -> float32 ``[H, W]`` (planar depth in Sintel's scene units)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            _check_tag(f, path)
            wh = np.fromfile(f, dtype=np.int32, count=2)
            if wh.size != 2:
                raise CorruptFrame(f"{path}: truncated header (no width/height)")
            width, height = int(wh[0]), int(wh[1])
            size = width * height
            if not (width > 0 and height > 0 and 1 < size < 100000000):
                raise CorruptFrame(f"{path}: wrong input size (width = {width}, height = {height})")
            data = np.fromfile(f, dtype=np.float32, count=-1)
    except OSError as e:
        raise CorruptFrame(f"{path}: cannot read ({e})") from e
    if data.size != size:
        raise CorruptFrame(f"{path}: {data.size} float32 values after the header, expected {width}x{height}={size}")
    return data.reshape(height, width)


def write_dpt(path: str | Path, depth: np.ndarray) -> None:
    """Write float ``[H, W]`` as a Sintel ``.dpt`` (inverse of :func:`read_dpt`)."""
    depth = np.asarray(depth, dtype="<f4")
    h, w = depth.shape
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(b"PIEH")
        f.write(np.array([w, h], dtype="<i4").tobytes())
        f.write(np.ascontiguousarray(depth).tobytes())


def read_cam(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Sintel camera ``.cam`` -> ``(M [3, 3], N [3, 4])`` float64, with ``x = M N X``."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            _check_tag(f, path)
            M = np.fromfile(f, dtype="float64", count=9)
            N = np.fromfile(f, dtype="float64", count=12)
    except OSError as e:
        raise CorruptFrame(f"{path}: cannot read ({e})") from e
    if M.size != 9 or N.size != 12:
        raise CorruptFrame(f"{path}: truncated camera file (expected 9 + 12 float64 after the tag)")
    return M.reshape(3, 3), N.reshape(3, 4)


def write_cam(path: str | Path, M: np.ndarray, N: np.ndarray | None = None) -> None:
    """Write a Sintel ``.cam`` (tag, M 3x3, N 3x4 as float64); ``N`` defaults to ``[I | 0]``."""
    N = np.hstack([np.eye(3), np.zeros((3, 1))]) if N is None else N
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(b"PIEH")
        f.write(np.asarray(M, dtype="<f8").reshape(9).tobytes())
        f.write(np.asarray(N, dtype="<f8").reshape(12).tobytes())


def read_pfm(path: str | Path, slice_channels: int = 1) -> np.ndarray:
    """PFM -> float32 ``[C, H, W]`` with rows top-to-bottom and at most ``slice_channels`` channels.

    Same parsing as torchvision's ``_read_pfm`` (GeometryCrafter reads Monkaa with ``slice_channels=1``
    and takes ``[0]``).
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            header = f.readline().rstrip()
            if header not in (b"PF", b"Pf"):
                raise CorruptFrame(f"{path}: invalid PFM file (header {header[:8]!r}, expected b'PF' or b'Pf')")
            dim_match = re.match(rb"^(\d+)\s(\d+)\s$", f.readline())
            if not dim_match:
                raise CorruptFrame(f"{path}: malformed PFM header (expected b'W H\\n' on line 2)")
            w, h = (int(d) for d in dim_match.groups())
            try:
                scale = float(f.readline().rstrip())
            except ValueError as e:
                raise CorruptFrame(f"{path}: malformed PFM scale line") from e
            endian = "<" if scale < 0 else ">"
            data = np.fromfile(f, dtype=endian + "f")
    except OSError as e:
        raise CorruptFrame(f"{path}: cannot read ({e})") from e
    channels = 3 if header == b"PF" else 1
    if data.size != h * w * channels:
        raise CorruptFrame(f"{path}: {data.size} floats, expected {h}x{w}x{channels}")
    data = data.reshape(h, w, channels).transpose(2, 0, 1)  # [C, H, W], bottom row first
    data = np.flip(data, axis=1)
    return data[:slice_channels].astype(np.float32)


def write_pfm(path: str | Path, data: np.ndarray, little_endian: bool = True) -> None:
    """Write ``[H, W]`` (``Pf``) or ``[H, W, 3]`` (``PF``) rows top-to-bottom as a PFM (stored bottom-up)."""
    data = np.asarray(data, dtype=np.float32)
    header = b"Pf" if data.ndim == 2 else b"PF"
    h, w = data.shape[:2]
    body = np.flipud(data).astype("<f4" if little_endian else ">f4")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header + b"\n" + b"%d %d\n" % (w, h) + (b"-1.0\n" if little_endian else b"1.0\n"))
        f.write(np.ascontiguousarray(body).tobytes())


def _open_array(path: Path, dtype=None) -> np.ndarray:
    try:
        with Image.open(path) as im:
            return np.array(im, dtype=dtype) if dtype is not None else np.asarray(im).copy()
    except (OSError, ValueError) as e:
        raise CorruptFrame(f"{path}: cannot decode image ({e})") from e


def read_kitti_depth(path: str | Path) -> np.ndarray:
    """KITTI depth-annotated PNG -> float64 metres ``[H, W]``, ``-1`` where the PNG is 0.

    Like the devkit, a file whose maximum is <= 255 is rejected (an 8-bit map, not KITTI depth).
    """
    path = Path(path)
    png = _open_array(path, dtype=int)
    if png.ndim != 2:
        raise CorruptFrame(f"{path}: expected a single-channel 16-bit PNG, got shape {png.shape}")
    if np.max(png) <= 255:
        raise CorruptFrame(f"{path}: max value {np.max(png)} <= 255: not a 16-bit KITTI depth map")
    depth = png.astype(np.float64) / 256.0
    depth[png == 0] = -1.0
    return depth


def read_mm_depth(path: str | Path) -> np.ndarray:
    """uint16 millimetre depth PNG (ScanNet, GMU Kitchens) -> float64 metres ``[H, W]`` (0 = no reading)."""
    path = Path(path)
    arr = _open_array(path)
    if arr.ndim != 2:
        raise CorruptFrame(f"{path}: expected a single-channel depth PNG, got shape {arr.shape}")
    return arr / 1000.0


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file -> uint8 ``[H, W, 3]`` (PIL decode; grayscale tiled, alpha dropped)."""
    path = Path(path)
    img = _open_array(path).astype(np.uint8)
    if img.ndim == 2:
        img = np.tile(img[..., None], (1, 1, 3))
    else:
        img = img[..., :3]
    return np.ascontiguousarray(img)
