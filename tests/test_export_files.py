"""Exports: streamed npz (np.load alone), the Prediction read back, binary PLY (header parse), disparity video."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from gcrafter.export import (
    Prediction,
    PredictionError,
    StreamingNpzWriter,
    colorize_disparity,
    disparity_range,
    npz_is_complete,
    read_npz_header,
    read_ply,
    read_ply_header,
    read_prediction,
    write_disparity_video,
    write_ply,
)
from gcrafter.media.frames import read_frames
from tests.released_reference import robust_min_max


def _points(T=4, H=6, W=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(T, H, W, 3, generator=g) + 0.5
    mask = torch.rand(T, H, W, generator=g) > 0.2
    return pts, mask


def test_streaming_npz_equals_savez(tmp_path):
    pts, mask = _points()
    path = tmp_path / "out" / "clip.npz"
    with StreamingNpzWriter(path, 4, 6, 8) as w:
        w.write(2, pts[2:], mask[2:])  # any order
        w.write(0, pts[:2], mask[:2])
        w.add_array("intrinsics", np.ones((4, 4), np.float32))
    data = np.load(path)
    assert set(data.files) == {"point_map", "mask", "intrinsics"}
    assert data["point_map"].dtype == np.float16 and data["mask"].dtype == np.bool_
    np.testing.assert_array_equal(data["point_map"], pts.numpy().astype(np.float16))
    np.testing.assert_array_equal(data["mask"], mask.numpy())
    ref = tmp_path / "ref.npz"
    np.savez(ref, point_map=pts.numpy().astype(np.float16), mask=mask.numpy())
    for key in ("point_map", "mask"):
        np.testing.assert_array_equal(np.load(ref)[key], data[key])
    assert npz_is_complete(path, 4) and not npz_is_complete(path, 5)
    assert read_npz_header(path)["point_map"] == ((4, 6, 8, 3), np.dtype(np.float16))
    assert [p.name for p in path.parent.iterdir()] == ["clip.npz"]  # no temporary files left


def test_npz_writer_never_leaves_a_partial_file(tmp_path):
    pts, mask = _points()
    path = tmp_path / "clip.npz"
    with pytest.raises(RuntimeError, match="never written"):
        with StreamingNpzWriter(path, 4, 6, 8) as w:
            w.write(0, pts[:3], mask[:3])
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="boom"):
        with StreamingNpzWriter(path, 4, 6, 8) as w:
            w.write(0, pts[:1], mask[:1])
            raise ValueError("boom")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="outside"):
        StreamingNpzWriter(path, 4, 6, 8).write(3, pts[:2], mask[:2])
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 truncated")
    assert not npz_is_complete(tmp_path / "junk.npz")


def test_compressed_npz(tmp_path):
    pts, mask = _points()
    with StreamingNpzWriter(tmp_path / "c.npz", 4, 6, 8, compress=True) as w:
        w.write(0, pts, mask)
    np.testing.assert_array_equal(np.load(tmp_path / "c.npz")["mask"], mask.numpy())


def test_one_prediction_type_read_from_the_writer_output(tmp_path):
    import gcrafter.eval as ev
    import gcrafter.poses as po

    assert ev.Prediction is po.Prediction is Prediction  # evaluation and poses share the type
    pts, mask = (x.numpy() for x in _points(T=3))
    with StreamingNpzWriter(tmp_path / "p.npz", 3, 6, 8) as w:
        w.write(0, pts, mask)
        w.add_array("focal", np.array([5.0, 6.0, 7.0]))
    pred = read_prediction(tmp_path / "p.npz", intrinsics=True)
    assert pred.kind == "point_map" and pred.values.dtype == np.float32 and pred.point_map is pred.values
    assert np.allclose(pred.values, pts.astype(np.float16).astype(np.float32)) and np.array_equal(pred.mask, mask)
    assert np.allclose(pred.K[1], [6.0, 6.0, 3.5, 2.5]) and pred.path == tmp_path / "p.npz"
    assert read_prediction(tmp_path / "p.npz").K is None  # intrinsics only when asked for
    np.savez(tmp_path / "d.npz", disparity=np.ones((3, 6, 8), np.float16))
    d = read_prediction(tmp_path / "d.npz")
    assert d.kind == "disparity" and d.mask is None and d.values.dtype == np.float32
    with pytest.raises(PredictionError, match="not a point map"):
        _ = d.point_map
    with pytest.raises(PredictionError, match="missing key 'point_map'"):
        read_prediction(tmp_path / "d.npz", kinds=("point_map",))
    np.savez(tmp_path / "one.npz", point_map=pts[0], mask=mask[0])
    assert read_prediction(tmp_path / "one.npz", single_frame=True).values.shape == (1, 6, 8, 3)
    with pytest.raises(PredictionError, match=r"expected \[T, H, W, 3\]"):
        read_prediction(tmp_path / "one.npz")
    np.savez(tmp_path / "int.npz", depth=np.ones((3, 6, 8), np.int32))
    with pytest.raises(PredictionError, match="expected a float array"):
        read_prediction(tmp_path / "int.npz")
    with pytest.raises(PredictionError, match="not found"):
        read_prediction(tmp_path / "nope.npz")


def test_ply_binary_little_endian(tmp_path):
    pts, mask = _points(T=1)
    colors = torch.rand(6, 8, 3).numpy()
    pts = pts[0].numpy()
    pts[0, 0] = np.nan  # dropped
    n = write_ply(tmp_path / "f.ply", pts, colors, mask[0].numpy())
    keep = mask[0].numpy().copy()
    keep[0, 0] = False
    assert n == keep.sum()
    header, offset = read_ply_header(tmp_path / "f.ply")
    assert header["format"] == "binary_little_endian" and header["vertex"] == n
    assert header["properties"] == [("float", "x"), ("float", "y"), ("float", "z"), ("uchar", "red"),
                                    ("uchar", "green"), ("uchar", "blue")]
    assert (tmp_path / "f.ply").stat().st_size == offset + n * 15
    v = read_ply(tmp_path / "f.ply")
    np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], -1), pts[keep])
    np.testing.assert_array_equal(v["red"], (colors[keep][:, 0] * 255 + 0.5).astype(np.uint8))


def test_disparity_video(tmp_path):
    pts, mask = _points(T=5, H=16, W=24)
    z = pts[..., 2]
    lo, hi = disparity_range(iter([z[:2], z[2:]]))
    assert (lo, hi) == robust_min_max(1.0 / (z + 1e-4))  # the released pmap_to_disp range
    rgb = colorize_disparity(z, mask, lo, hi)
    assert rgb.shape == (5, 16, 24, 3) and rgb.dtype == np.uint8
    assert (rgb[~mask.numpy()] == 0).all()
    # nearer (larger disparity) is brighter in inferno
    near, far = z.argmin(), z.argmax()
    flat_rgb, flat_mask = rgb.reshape(-1, 3), mask.reshape(-1)
    if flat_mask[near] and flat_mask[far]:
        assert flat_rgb[near].astype(int).sum() > flat_rgb[far].astype(int).sum()
    path = write_disparity_video(tmp_path / "d.mp4", lambda: iter([(z[:3], mask[:3]), (z[3:], mask[3:])]), fps=10)
    cap = cv2.VideoCapture(str(path))
    frames = 0
    while cap.read()[0]:
        frames += 1
    assert frames == 5


def test_disparity_range_leaves_out_non_finite_depths(tmp_path):
    pts, mask = _points(T=4, H=16, W=24)
    z = pts[..., 2].clone()
    z[0] *= 0.5  # frame 0 is the nearest: it sets the top of the range
    want = robust_min_max(1.0 / (z + 1e-4))
    z[0, 0, 0] = float("nan")  # one bad pixel must not drop its chunk (here frames 0-1) from the range
    z[1, 3, 4] = float("inf")  # disparity 0: the far end, a finite value like in the release
    for chunks in ([z[:2], z[2:]], [z[:1], z[1:]]):
        lo, hi = disparity_range(iter(chunks))
        assert lo == pytest.approx(want[0], rel=1e-3) and hi == pytest.approx(want[1], rel=1e-3)
    rgb = colorize_disparity(z, torch.ones_like(mask), *want)
    assert (rgb[0, 0, 0] == 0).all()  # a NaN pixel is black
    assert disparity_range(iter([torch.full((2, 4, 4), float("nan"))])) == (0.0, 1.0)


def _decode(path):
    """``(frames [T, H, W, 3] uint8 RGB, fourcc, fps)`` of an mp4."""
    cap = cv2.VideoCapture(str(path))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode(errors="replace")
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    return read_frames(path), fourcc, fps


def test_disparity_video_is_h264_full_size_and_atomic(tmp_path):
    for H, W in ((16, 24), (15, 23)):  # odd sizes: H.264 needs even ones, no pixel of the map may be lost
        v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
        z = (1.0 + (u + v) / (H + W)).expand(3, H, W) * torch.tensor([1.0, 1.2, 1.4])[:, None, None]  # smooth
        mask = torch.ones(3, H, W, dtype=torch.bool)
        mask[:, :2, :2] = False
        path = write_disparity_video(tmp_path / f"d{W}.mp4", lambda z=z, mask=mask: iter([(z, mask)]), fps=12)
        frames, fourcc, fps = _decode(path)
        assert fourcc.lower() in ("h264", "avc1") and fps == 12  # browsers play H.264, as the released app's
        assert frames.shape[0] == 3 and frames.shape[1:3] == (H + H % 2, W + W % 2)
        want = colorize_disparity(z, mask, *disparity_range(iter([z])))
        assert np.abs(frames[:, :H, :W].astype(int) - want).mean() < 10  # lossy (4:2:0 on a tiny frame), same picture
        if H % 2:  # the extra row and column repeat the last ones
            pad = frames.astype(int)
            assert np.abs(pad[:, H] - pad[:, H - 1]).mean() < 10 and np.abs(pad[:, :, W] - pad[:, :, W - 1]).mean() < 10

    def failing():
        yield z[:1], mask[:1]
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_disparity_video(tmp_path / "broken.mp4", failing, fps=12)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d23.mp4", "d24.mp4"]  # no broken or partial file


def test_truncated_ply_names_the_file(tmp_path):
    pts, mask = _points(T=1)
    f = tmp_path / "cut.ply"
    write_ply(f, pts[0].numpy(), None, mask[0].numpy())
    f.write_bytes(f.read_bytes()[:-7])
    for mmap in (False, True):
        with pytest.raises(ValueError, match=r"cut\.ply: truncated PLY"):
            read_ply(f, mmap=mmap)


def test_non_finite_points_are_counted(tmp_path, caplog):
    pts, mask = _points(T=1)
    pts = pts[0].numpy()
    m = mask[0].numpy().copy()
    pts[0, :3] = np.nan
    m[0, :3] = [True, True, False]  # two bad points inside the mask, one outside
    with caplog.at_level("WARNING", logger="gcrafter.export"):
        n = write_ply(tmp_path / "p.ply", pts, None, m)
    assert n == m.sum() - 2
    assert any("p.ply" in r.getMessage() and "2 points are not finite" in r.getMessage() for r in caplog.records)
