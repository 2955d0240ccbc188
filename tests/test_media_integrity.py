"""Image completeness: cut JPEGs and damaged PNGs are corrupt even where OpenCV decodes them partly."""

from __future__ import annotations

import io
import struct
import zlib

import cv2
import numpy as np
import pytest

from gcrafter.media import (
    CorruptImageError,
    check_image_bytes,
    check_image_file,
    image_format,
    verify_image_bytes,
)


def _image(h: int = 48, w: int = 64, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)  # [H, W, 3] BGR noise: long entropy data


def _encode(ext: str, img: np.ndarray, params: list[int] | None = None) -> bytes:
    ok, buf = cv2.imencode(ext, img, params or [])
    assert ok
    return buf.tobytes()


def _reads(path, data: bytes) -> bool:
    path.write_bytes(data)
    return cv2.imread(str(path), cv2.IMREAD_COLOR) is not None


@pytest.mark.parametrize("params", [
    [],
    [cv2.IMWRITE_JPEG_PROGRESSIVE, 1],
    [cv2.IMWRITE_JPEG_RST_INTERVAL, 2],
    [cv2.IMWRITE_JPEG_QUALITY, 100, cv2.IMWRITE_JPEG_OPTIMIZE, 1],
])
def test_complete_jpeg_variants_pass(params):
    data = _encode(".jpg", _image(), params)
    assert image_format(data) == "jpeg"
    assert check_image_bytes(data) is None
    assert check_image_bytes(data + b"\x00" * 7) is None  # padding after EOI is allowed


def test_jpeg_with_exif_segment_passes():
    pil = pytest.importorskip("PIL.Image")
    img = pil.fromarray(_image(64, 80))
    out = io.BytesIO()
    exif = pil.Exif()
    exif[0x010E] = "a description"
    img.save(out, "JPEG", exif=exif.tobytes(), quality=90)
    assert check_image_bytes(out.getvalue()) is None


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.95])
def test_cut_jpeg_is_corrupt_although_opencv_reads_it(tmp_path, fraction):
    data = _encode(".jpg", _image())
    cut = data[: int(len(data) * fraction)]
    assert _reads(tmp_path / "cut.jpg", cut)  # libjpeg fills the missing rows: the reason this check exists
    reason = check_image_bytes(cut)
    assert reason is not None and "truncated" in reason


def test_jpeg_cut_inside_a_header_segment():
    data = _encode(".jpg", _image())
    assert "truncated" in check_image_bytes(data[:30])


def test_png_complete_and_damaged():
    data = _encode(".png", _image())
    assert image_format(data) == "png" and check_image_bytes(data) is None
    assert "IEND" in check_image_bytes(data[:-12])
    flipped = bytearray(data)
    idat = data.index(b"IDAT")
    flipped[idat + 20] ^= 0xFF
    assert "CRC" in check_image_bytes(bytes(flipped))
    assert "truncated" in check_image_bytes(data[: len(data) // 2])


def test_png_16_bit_depth_passes():
    depth = (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) * 13)
    assert check_image_bytes(_encode(".png", depth)) is None


def test_png_chunk_order():
    ihdr = b"IHDR" + struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    iend = b"IEND"
    chunk = lambda body: struct.pack(">I", len(body) - 4) + body + struct.pack(">I", zlib.crc32(body))  # noqa: E731
    good = b"\x89PNG\r\n\x1a\n" + chunk(ihdr) + chunk(iend)
    assert check_image_bytes(good) is None
    assert "IHDR" in check_image_bytes(b"\x89PNG\r\n\x1a\n" + chunk(iend))


def test_other_formats():
    for ext in (".bmp", ".webp", ".tiff"):
        data = _encode(ext, _image())
        assert check_image_bytes(data) is None, ext
    assert "truncated" in check_image_bytes(_encode(".bmp", _image())[:500])
    assert "truncated" in check_image_bytes(_encode(".webp", _image())[:100])
    assert check_image_bytes(b"") == "empty (0 bytes)"
    assert "not a JPEG" in check_image_bytes(b"hello world, no image")


def test_verify_raises_named_error(tmp_path):
    data = _encode(".jpg", _image())
    verify_image_bytes(data, "000.rgb.jpg")
    with pytest.raises(CorruptImageError, match=r"000\.rgb\.jpg: corrupt image \(.*truncated") as err:
        verify_image_bytes(data[:200], "000.rgb.jpg")
    assert err.value.name == "000.rgb.jpg" and "truncated" in err.value.reason
    assert isinstance(err.value, ValueError)
    f = tmp_path / "a.jpg"
    f.write_bytes(data[:-2])
    assert "EOI" in check_image_file(f) or "truncated" in check_image_file(f)
    assert "cannot read" in check_image_file(tmp_path / "missing.jpg")
