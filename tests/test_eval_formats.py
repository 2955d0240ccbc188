"""Byte-level behaviour of the benchmark file readers (Sintel .dpt/.cam, PFM, KITTI and millimetre PNGs)."""

from __future__ import annotations

import numpy as np
import pytest

from data_prep.benchmarks.common import GTFrame, center_crop_box, even_trim, fill_invalid, frame_points
from data_prep.benchmarks.formats import (
    SINTEL_TAG,
    read_cam,
    read_dpt,
    read_kitti_depth,
    read_mm_depth,
    read_pfm,
    read_rgb,
    write_cam,
    write_dpt,
)
from data_prep.readers.base import CorruptFrame
from tests.eval_fixtures import save_png, save_png16


def test_pieh_tag_is_the_float():
    assert np.frombuffer(b"PIEH", dtype="<f4")[0] == SINTEL_TAG


def test_dpt_bytes_and_errors(tmp_path):
    depth = np.arange(6, dtype=np.float32).reshape(2, 3) + 0.5
    path = tmp_path / "a.dpt"
    path.write_bytes(b"PIEH" + np.array([3, 2], "<i4").tobytes() + depth.astype("<f4").tobytes())
    np.testing.assert_array_equal(read_dpt(path), depth)
    write_dpt(tmp_path / "b.dpt", depth)
    assert (tmp_path / "b.dpt").read_bytes() == path.read_bytes()
    path.write_bytes(path.read_bytes() + b"\0\0\0\0")  # trailing float breaks the reshape
    with pytest.raises(CorruptFrame, match="a.dpt"):
        read_dpt(path)
    path.write_bytes(b"HEIP" + path.read_bytes()[4:])
    with pytest.raises(CorruptFrame, match="wrong tag"):
        read_dpt(path)
    path.write_bytes(b"PIEH" + np.array([1, 1], "<i4").tobytes() + b"\0\0\0\0")  # size must be > 1
    with pytest.raises(CorruptFrame, match="wrong input size"):
        read_dpt(path)


def test_cam_layout(tmp_path):
    M = np.array([[1120.0, 0, 511.5], [0, 1120.0, 217.5], [0, 0, 1]])
    N = np.arange(12, dtype=np.float64).reshape(3, 4)
    path = tmp_path / "f.cam"
    path.write_bytes(b"PIEH" + M.astype("<f8").tobytes() + N.astype("<f8").tobytes())
    M2, N2 = read_cam(path)
    np.testing.assert_array_equal(M2, M)
    np.testing.assert_array_equal(N2, N)
    write_cam(tmp_path / "g.cam", M, N)
    assert (tmp_path / "g.cam").read_bytes() == path.read_bytes()
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(CorruptFrame, match="truncated"):
        read_cam(path)


@pytest.mark.parametrize("endian,scale", [("<f4", b"-1.0"), (">f4", b"1.0"), ("<f4", b"-0.00390625")])
def test_pfm_sign_of_scale_endianness_and_bottom_up_rows(tmp_path, endian, scale):
    top_down = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], np.float32)
    path = tmp_path / "d.pfm"
    path.write_bytes(b"Pf\n3 2\n" + scale + b"\n" + np.flipud(top_down).astype(endian).tobytes())
    out = read_pfm(path)
    assert out.shape == (1, 2, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out[0], top_down)  # the scale's magnitude is never multiplied in


def test_pfm_colour_and_malformed(tmp_path):
    rgb = np.arange(12, dtype=np.float32).reshape(2, 2, 3)
    path = tmp_path / "c.pfm"
    path.write_bytes(b"PF\n2 2\n-1\n" + np.flipud(rgb).astype("<f4").tobytes())
    np.testing.assert_array_equal(read_pfm(path, slice_channels=3), rgb.transpose(2, 0, 1))
    np.testing.assert_array_equal(read_pfm(path)[0], rgb[..., 0])
    for bad, msg in ((b"P6\n2 2\n-1\n", "invalid PFM"), (b"Pf\n2  2\n-1\n", "malformed"), (b"Pf\n2 2\n-1\n", "floats")):
        path.write_bytes(bad + b"\0" * (16 if msg != "floats" else 12))
        with pytest.raises(CorruptFrame, match=msg):
            read_pfm(path)
    path.write_bytes(b"Pf\n2 2 \n-1\n" + b"\0" * 16)  # torchvision's regex lets `$` match before the newline
    assert read_pfm(path).shape == (1, 2, 2)


def test_kitti_png_semantics(tmp_path):
    png = np.array([[0, 256, 512], [1000, 0, 2560]], np.uint16)
    save_png16(tmp_path / "k.png", png)
    d = read_kitti_depth(tmp_path / "k.png")
    assert d.dtype == np.float64
    np.testing.assert_array_equal(d, [[-1.0, 1.0, 2.0], [1000 / 256, -1.0, 10.0]])
    save_png16(tmp_path / "k8.png", np.array([[0, 255]], np.uint16))
    with pytest.raises(CorruptFrame, match="255"):
        read_kitti_depth(tmp_path / "k8.png")


def test_millimetre_png_and_rgb(tmp_path):
    save_png16(tmp_path / "d.png", np.array([[0, 1234, 65535]], np.uint16))
    np.testing.assert_array_equal(read_mm_depth(tmp_path / "d.png"), [[0.0, 1.234, 65.535]])
    save_png(tmp_path / "g.png", np.array([[7, 9]], np.uint8))
    assert read_rgb(tmp_path / "g.png").tolist() == [[[7, 7, 7], [9, 9, 9]]]
    save_png(tmp_path / "a.png", np.full((1, 2, 4), 5, np.uint8))
    assert read_rgb(tmp_path / "a.png").shape == (1, 2, 3)
    (tmp_path / "x.png").write_bytes(b"nope")
    with pytest.raises(CorruptFrame, match="x.png"):
        read_rgb(tmp_path / "x.png")


def test_released_conventions():
    depth = np.array([[2.0, 0.0, np.nan], [4.0, -1.0, 8.0], [1.0, 1.0, 1.0]])
    d, disp, valid = fill_invalid(depth, depth < 1e-5)
    assert valid.tolist() == [[True, False, False], [True, False, True], [True, True, True]]
    assert d[0, 1] == 1e-5 and d[0, 2] == 1e-5 and disp[0, 1] == 0 and disp[1, 0] == 0.25
    frame = GTFrame(np.zeros((3, 3, 3), np.uint8), d, disp, valid, (2.0, 2.0, 1.0, 1.0))
    trimmed = even_trim(frame)
    assert trimmed.depth.shape == (2, 2) and trimmed.K == (2.0, 2.0, 1.0, 1.0)  # offset (3 - 2) // 2 = 0
    pts = frame_points(frame)
    assert pts.dtype == np.float32
    np.testing.assert_allclose(pts[1, 2], [(2 - 1) / 2 * 8, (1 - 1) / 2 * 8, 8])  # X = (u - cx) z / fx
    assert center_crop_box(436, 1024, (436, 872)) == (slice(0, 436), slice(76, 948))
    assert center_crop_box(300, 700, (368, 736)) == (slice(0, 300), slice(0, 700))  # never None, never padded


def test_float16_writer_matches_numpy():
    from data_prep.benchmarks.writer import _to_float16

    rng = np.random.default_rng(0)
    x = (rng.standard_normal(100_000) * np.exp(rng.uniform(-25, 12, 100_000))).astype(np.float32)
    x[:6] = [1e-5, -1e-5, 65504, 65520, 5.96e-8, 2.98e-8]
    with np.errstate(over="ignore"):
        assert np.array_equal(_to_float16(x).view(np.uint16), x.astype(np.float16).view(np.uint16))
