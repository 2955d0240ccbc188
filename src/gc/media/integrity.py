"""Whether encoded image bytes are complete: a cut or damaged file is corrupt even when a decoder
returns a partly grey image from it (libjpeg and libpng fill the missing rows and only warn on stderr).

Checked structurally, without decoding pixels:

- JPEG: the marker segments from SOI to EOI (segment lengths inside the data, the entropy-coded scans
  walked to the next marker); no EOI = truncated. Bytes after EOI are allowed (appended metadata).
- PNG: the 8-byte signature, every chunk's length and CRC-32, IHDR first, IEND present.
- WebP: the RIFF size against the data length. BMP: the header's file size against the data length.
- TIFF: the signature only (its strips are not walked).

API: :func:`check_image_bytes` (the reason, or ``None`` when the bytes are complete),
:func:`verify_image_bytes` (raises :class:`CorruptImageError`), :func:`check_image_file`.
"""

from __future__ import annotations

import re
import struct
import zlib
from pathlib import Path

__all__ = [
    "CorruptImageError",
    "check_image_bytes",
    "check_image_file",
    "image_format",
    "verify_image_bytes",
]

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
# JPEG markers that stand alone (no length field): TEM, RST0-7, SOI, EOI.
_STANDALONE = {0x01, *range(0xD0, 0xD8), 0xD8, 0xD9}


class CorruptImageError(ValueError):
    """Image bytes that are truncated or damaged; ``name`` is the file or member, ``reason`` what is wrong."""

    def __init__(self, name: str, reason: str):
        super().__init__(f"{name}: corrupt image ({reason})")
        self.name, self.reason = name, reason


def image_format(data: bytes) -> str | None:
    """``"jpeg"``, ``"png"``, ``"webp"``, ``"bmp"`` or ``"tiff"`` from the leading bytes; ``None`` if unknown."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == _PNG_SIG:
        return "png"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    if data[:2] == b"BM":
        return "bmp"
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return "tiff"
    return None


# the first 0xFF of entropy-coded data that starts a marker: not a stuffed 0x00, a restart 0xD0-0xD7 or a fill 0xFF
_SCAN_END = re.compile(rb"\xff[^\x00\xd0-\xd7\xff]")


def _check_jpeg(data: bytes) -> str | None:
    n, pos = len(data), 2  # after SOI
    while True:
        # Next marker: 0xFF (fill bytes 0xFF allowed) then a code byte.
        if pos >= n:
            return f"no end-of-image marker (EOI) in {n} bytes: truncated"
        if data[pos] != 0xFF:
            return f"expected a marker at byte {pos}, found 0x{data[pos]:02x}"
        while pos < n and data[pos] == 0xFF:
            pos += 1
        if pos >= n:
            return f"no end-of-image marker (EOI) in {n} bytes: truncated"
        code = data[pos]
        pos += 1
        if code == 0xD9:
            return None
        if code in _STANDALONE:
            continue
        if pos + 2 > n:
            return f"segment 0xFF{code:02X} at byte {pos - 2} cut short: truncated"
        (length,) = struct.unpack_from(">H", data, pos)
        if length < 2 or pos + length > n:
            return f"segment 0xFF{code:02X} at byte {pos - 2} claims {length} bytes, {n - pos} left: truncated"
        pos += length
        if code == 0xDA:  # start of scan: entropy-coded data up to the next real marker
            m = _SCAN_END.search(data, pos)  # skips stuffed 0xFF00, restart markers and fill bytes
            if m is None:
                return f"scan data runs to the end of the {n} bytes without EOI: truncated"
            pos = m.start()


def _check_png(data: bytes) -> str | None:
    n, pos, first = len(data), 8, True
    while True:
        if pos + 8 > n:
            return f"no IEND chunk in {n} bytes: truncated"
        length, ctype = struct.unpack_from(">I4s", data, pos)
        end = pos + 8 + length + 4
        if end > n:
            return f"chunk {ctype!r} at byte {pos} claims {length} bytes, {n - pos - 12} left: truncated"
        (crc,) = struct.unpack_from(">I", data, end - 4)
        if zlib.crc32(data[pos + 4 : end - 4]) != crc:
            return f"chunk {ctype.decode('latin-1')!r} at byte {pos} fails its CRC-32: damaged"
        if first and ctype != b"IHDR":
            return f"first chunk is {ctype.decode('latin-1')!r}, expected 'IHDR'"
        first = False
        if ctype == b"IEND":
            return None
        pos = end


def check_image_bytes(data: bytes) -> str | None:
    """Why the encoded image ``data`` is corrupt (one short phrase), or ``None`` when it is complete.

    The format comes from the leading bytes, not a file name. Unknown or empty data is reported too.
    """
    if not data:
        return "empty (0 bytes)"
    fmt = image_format(data)
    if fmt == "jpeg":
        return _check_jpeg(data)
    if fmt == "png":
        return _check_png(data)
    if fmt == "webp":
        (size,) = struct.unpack_from("<I", data, 4)
        return None if len(data) >= size + 8 else f"RIFF header says {size + 8} bytes, file has {len(data)}: truncated"
    if fmt == "bmp":
        if len(data) < 6:
            return f"{len(data)} bytes: truncated header"
        (size,) = struct.unpack_from("<I", data, 2)
        return None if size == 0 or len(data) >= size else f"header says {size} bytes, file has {len(data)}: truncated"
    if fmt == "tiff":
        return None
    return f"not a JPEG, PNG, WebP, BMP or TIFF image (first bytes {data[:8].hex()})"


def verify_image_bytes(data: bytes, name: str = "image") -> None:
    """Raise :class:`CorruptImageError` naming ``name`` when :func:`check_image_bytes` finds a fault."""
    reason = check_image_bytes(data)
    if reason is not None:
        raise CorruptImageError(name, reason)


def check_image_file(path: str | Path) -> str | None:
    """:func:`check_image_bytes` on a file's contents (an unreadable file is a reason too)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        return f"cannot read ({exc.strerror or exc})"
    return check_image_bytes(data)
