"""Image I/O shared by the readers: EXR (via the ``OpenEXR`` 3.x package; cv2 here has no EXR codec),
float16-in-PNG, 16-bit PNG and 8-bit RGB. Every reader raises :class:`CorruptFrame` naming the path.

API (all arrays are numpy, rows first):

- ``read_exr(path, channel=None) -> float32 [H, W] or [H, W, C]``
- ``exr_channel_names(path) -> list[str]``
- ``write_exr(path, array, channel_names, half=False)``
- ``read_png_float16(path) -> float32 [H, W]`` / ``write_png_float16(path, array)``
- ``read_png_uint16(path) -> uint16 [H, W] or [H, W, C]`` (channels in file order R, G, B[, A])
- ``read_rgb(path) -> uint8 [H, W, 3]`` RGB / ``decode_rgb(buffer, what) -> uint8 [H, W, 3]`` RGB
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from gcrafter.media.integrity import check_image_bytes, image_format

from .base import CorruptFrame

__all__ = [
    "decode_rgb",
    "exr_channel_names",
    "imread",
    "read_exr",
    "read_png_float16",
    "read_png_uint16",
    "read_rgb",
    "write_exr",
    "write_png_float16",
]

_COLOUR = ("R", "G", "B", "A")
_CV2_ORDER = ("B", "G", "R", "A")  # cv2.imread channel order for colour EXRs


def _open_exr(path: str | Path) -> dict[str, np.ndarray]:
    """All channels of the first part of an EXR as ``{name: [H, W] array}`` (half or float32)."""
    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        return {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except Exception as e:  # OpenEXR raises RuntimeError for missing or undecodable files
        raise CorruptFrame(f"{path}: cannot read EXR ({e})") from e


def _find(channels: dict[str, np.ndarray], name: str) -> str | None:
    """Channel key equal to ``name`` or ending with ``.name`` (layered files such as ``depth.Y``)."""
    if name in channels:
        return name
    hits = [k for k in channels if k.endswith("." + name)]
    return hits[0] if len(hits) == 1 else None


def exr_channel_names(path: str | Path) -> list[str]:
    """Channel names of an EXR's first part, as stored (sorted by the format)."""
    return list(_open_exr(path))


def read_exr(path: str | Path, channel: str | int | Sequence[str] | None = None) -> np.ndarray:
    """Read an EXR (half or float32 channels) into float32.

    ``channel``:
      - ``None``: the only channel ``[H, W]``; or ``[H, W, C]`` in R, G, B(, A) order for colour files;
        or ``[H, W, C]`` in stored (alphabetical) order for other channel sets.
      - a name (``"Y"``, ``"G"``, ``"Z"``...): that channel ``[H, W]``; layered names ``"<layer>.G"`` match too.
        A file with one channel under another name is an error (names are checked, never guessed).
      - a sequence of names: the first that exists ``[H, W]``.
      - an int ``i``: ``cv2.imread(path, IMREAD_ANYDEPTH | IMREAD_ANYCOLOR)[..., i]`` semantics, i.e. index
        into B, G, R, A for colour files, ``0`` = the only channel of a single-channel file. For porting
        loaders written against cv2 (e.g. MatrixCity's ``[..., 0]``).
    Raises :class:`CorruptFrame` naming the path for unreadable files or missing channels.
    """
    chans = _open_exr(path)
    if not chans:
        raise CorruptFrame(f"{path}: EXR has no channels")
    names = list(chans)
    if channel is None:
        if len(names) == 1:
            out = chans[names[0]]
        elif all(c in chans for c in _COLOUR[:3]):
            out = np.stack([chans[c] for c in _COLOUR if c in chans], axis=-1)  # [H, W, 3|4]
        else:
            out = np.stack([chans[c] for c in names], axis=-1)  # [H, W, C]
        return out.astype(np.float32)
    if isinstance(channel, int):
        if len(names) == 1:
            order = names
        else:
            order = [c for c in _CV2_ORDER if c in chans] or names
        if not -len(order) <= channel < len(order):
            raise CorruptFrame(f"{path}: channel index {channel} out of range for channels {order}")
        return chans[order[channel]].astype(np.float32)
    wanted = [channel] if isinstance(channel, str) else list(channel)
    for name in wanted:
        key = _find(chans, name)
        if key is not None:
            return chans[key].astype(np.float32)
    raise CorruptFrame(f"{path}: EXR has no channel {' or '.join(wanted)}; channels: {names}")


def write_exr(path: str | Path, array: np.ndarray, channel_names: Sequence[str], half: bool = False) -> None:
    """Write ``array`` ``[H, W]`` (one name) or ``[H, W, C]`` (C names) as a ZIP-compressed scanline EXR."""
    arr = np.asarray(array)
    if arr.ndim == 2:
        arr = arr[..., None]  # [H, W, 1]
    if arr.shape[-1] != len(channel_names):
        raise ValueError(f"{path}: array has {arr.shape[-1]} channels but {len(channel_names)} names given")
    dtype = np.float16 if half else np.float32
    chans = {n: np.ascontiguousarray(arr[..., i].astype(dtype)) for i, n in enumerate(channel_names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    OpenEXR.File(header, chans).write(str(path))


def _decode(data: bytes, flags: int, what) -> np.ndarray | None:
    """``cv2.imdecode`` of complete image bytes. A cut or damaged JPEG/PNG raises :class:`CorruptFrame` naming
    ``what``: libjpeg decodes a truncated JPEG with grey rows and only warns (:mod:`gcrafter.media.integrity`)."""
    if image_format(data) in ("jpeg", "png") and (reason := check_image_bytes(data)) is not None:
        raise CorruptFrame(f"{what}: corrupt image ({reason})")
    return cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None


def imread(path: str | Path, flags: int) -> np.ndarray | None:
    """``cv2.imread`` that refuses incomplete files (see :func:`_decode`); None where OpenCV cannot decode."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise CorruptFrame(f"{path}: cannot read ({e.strerror or e})") from e
    return _decode(data, flags, path)


def read_png_uint16(path: str | Path) -> np.ndarray:
    """A 16-bit PNG as uint16 ``[H, W]`` (or ``[H, W, C]``, channels R, G, B[, A]); CorruptFrame otherwise."""
    arr = imread(path, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise CorruptFrame(f"{path}: cannot decode PNG")
    if arr.dtype != np.uint16:
        raise CorruptFrame(f"{path}: expected a 16-bit PNG, got {arr.dtype}")
    if arr.ndim == 3:
        arr = arr[..., [2, 1, 0, 3][: arr.shape[-1]]] if arr.shape[-1] in (3, 4) else arr  # BGR(A) -> RGB(A)
    return arr


def read_png_float16(path: str | Path) -> np.ndarray:
    """A single-channel uint16 PNG whose bits are IEEE float16 (DynamicReplica, MidAir) -> float32 ``[H, W]``."""
    arr = read_png_uint16(path)
    if arr.ndim != 2:
        raise CorruptFrame(f"{path}: expected a single-channel float16-in-PNG, got shape {arr.shape}")
    return arr.view(np.float16).astype(np.float32)


def write_png_float16(path: str | Path, array: np.ndarray) -> None:
    """Write float ``[H, W]`` as a uint16 PNG holding float16 bits (inverse of :func:`read_png_float16`)."""
    bits = np.ascontiguousarray(np.asarray(array, dtype=np.float16)).view(np.uint16)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), bits):
        raise OSError(f"{path}: cv2.imwrite failed")


def decode_rgb(buffer: bytes | np.ndarray, what: str) -> np.ndarray:
    """Decode encoded image bytes (PNG/JPEG...) to uint8 RGB ``[H, W, 3]``; ``what`` names the source in errors."""
    # a uint8 array, bytes, or an HDF5 opaque / bytes scalar read as np.void / np.bytes_
    raw = buffer.tobytes() if isinstance(buffer, (np.ndarray, np.generic)) else bytes(buffer)
    img = _decode(raw, cv2.IMREAD_COLOR, what)
    if img is None:
        raise CorruptFrame(f"{what}: cannot decode image bytes")
    return np.ascontiguousarray(img[..., ::-1])  # BGR -> RGB


def read_rgb(path: str | Path) -> np.ndarray:
    """An 8-bit image file (PNG, JPEG...) as uint8 RGB ``[H, W, 3]``; CorruptFrame naming the path otherwise."""
    img = imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise CorruptFrame(f"{path}: cannot decode image")
    return np.ascontiguousarray(img[..., ::-1])  # BGR -> RGB
