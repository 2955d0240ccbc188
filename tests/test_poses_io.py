"""Readers and writers of the pose tool: COLMAP text, poses npz/JSON, PLY, predictions, videos, masks, tracks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import roma
import torch

from gcrafter.poses.io import load_frames, load_masks, load_prediction, load_tracks
from gcrafter.poses.writers import COLMAP_PIXEL_OFFSET, write_colmap, write_ply, write_poses
from tests.poses_fixtures import (
    qvec_to_rotmat,
    read_colmap_cameras,
    read_colmap_images,
    read_ply,
    write_mp4,
    write_png_folder,
)


def _random_c2w(T: int, seed: int = 0) -> np.ndarray:
    g = torch.Generator().manual_seed(seed)
    R = roma.rotvec_to_rotmat(torch.randn(T, 3, generator=g, dtype=torch.float64) * 1.5).numpy()
    P = np.tile(np.eye(4), (T, 1, 1))
    P[:, :3, :3] = R
    P[:, :3, 3] = np.random.default_rng(seed).normal(size=(T, 3))
    return P


@pytest.mark.parametrize("shared", [True, False])
def test_colmap_round_trip(tmp_path, shared):
    T = 5
    c2w = _random_c2w(T)
    K = np.array([[100.0 + t, 101.0 + t, 63.5, 47.5] for t in range(T)])
    names = [f"frame_{t:05d}.png" for t in range(T)]
    pts = np.random.default_rng(1).normal(size=(7, 3))
    cols = np.random.default_rng(2).integers(0, 255, (7, 3)).astype(np.uint8)
    write_colmap(tmp_path, c2w, K, names, 128, 96, shared_camera=shared, points=pts, colors=cols)
    cams = read_colmap_cameras(tmp_path / "cameras.txt")
    imgs = read_colmap_images(tmp_path / "images.txt")
    assert len(cams) == (1 if shared else T) and len(imgs) == T
    for i, im in sorted(imgs.items()):
        t = i - 1
        assert im["name"] == names[t] and im["points2d"] == 0
        cam = cams[im["camera"]]
        assert cam["model"] == "PINHOLE" and (cam["width"], cam["height"]) == (128, 96)
        fx, fy, cx, cy = cam["params"]
        k = K[0] if shared else K[t]
        assert np.allclose([fx, fy, cx - COLMAP_PIXEL_OFFSET, cy - COLMAP_PIXEL_OFFSET], k)
        assert abs(np.linalg.norm(im["q"]) - 1) < 1e-9
        w2c = np.eye(4)
        w2c[:3, :3], w2c[:3, 3] = qvec_to_rotmat(im["q"]), im["t"]
        assert np.allclose(np.linalg.inv(w2c), c2w[t], atol=1e-9)
    lines = [ln for ln in (tmp_path / "points3D.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == 7 and [int(x) for x in lines[0].split()[4:7]] == cols[0].tolist()
    write_colmap(tmp_path, c2w, K, names, 128, 96)
    assert [ln for ln in (tmp_path / "points3D.txt").read_text().splitlines() if not ln.startswith("#")] == []


def test_poses_npz_json(tmp_path):
    c2w = _random_c2w(3, 5)
    K = np.array([50.0, 50.0, 31.5, 23.5])
    npz, js = write_poses(tmp_path / "poses", c2w, K, ["a.png", "b.png", "c.png"], 64, 48, {"depth_scale": np.ones(3)})
    z = np.load(npz)
    assert np.allclose(z["c2w"], c2w) and np.allclose(z["w2c"] @ z["c2w"], np.eye(4)) and z["K"].shape == (3, 4)
    assert z["names"].tolist() == ["a.png", "b.png", "c.png"] and z["depth_scale"].shape == (3,)
    doc = json.loads(js.read_text())
    assert doc["width"] == 64 and np.allclose(doc["frames"][2]["c2w"], c2w[2]) and doc["frames"][1]["name"] == "b.png"


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
    pts = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    cols = np.random.default_rng(1).integers(0, 255, (20, 3)).astype(np.uint8)
    write_ply(tmp_path / "c.ply", pts, cols, binary=binary)
    p, c = read_ply(tmp_path / "c.ply")
    assert np.allclose(p, pts, atol=1e-5) and np.array_equal(c, cols)
    write_ply(tmp_path / "e.ply", np.zeros((0, 3)), None, binary=binary)
    p, c = read_ply(tmp_path / "e.ply")
    assert p.shape == (0, 3) and c is None


def test_load_prediction_formats_and_errors(tmp_path):
    T, H, W = 3, 8, 10
    pm = np.ones((T, H, W, 3), np.float16)
    mask = np.ones((T, H, W), bool)
    mask[0, 0, 0] = False
    np.savez(tmp_path / "p.npz", point_map=pm, mask=mask)
    pred = load_prediction(tmp_path / "p.npz")
    assert pred.point_map.dtype == np.float32 and pred.K is None and not pred.mask[0, 0, 0] and pred.mask.sum() == T * H * W - 1
    np.savez(tmp_path / "k.npz", point_map=pm, mask=mask, intrinsics=np.array([[5.0, 0, 4.5], [0, 6.0, 3.5], [0, 0, 1]]))
    assert np.allclose(load_prediction(tmp_path / "k.npz").K, [[5.0, 6.0, 4.5, 3.5]] * T)
    np.savez(tmp_path / "f.npz", point_map=pm, mask=mask, focal=np.array([7.0, 8.0, 9.0]))
    assert np.allclose(load_prediction(tmp_path / "f.npz").K[2], [9.0, 9.0, 4.5, 3.5])
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_prediction(tmp_path / "nope.npz")
    np.savez(tmp_path / "bad.npz", depth=pm)
    with pytest.raises(ValueError, match="missing key 'point_map'"):
        load_prediction(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad2.npz", point_map=pm, mask=mask[:, :4])
    with pytest.raises(ValueError, match="'mask' has shape"):
        load_prediction(tmp_path / "bad2.npz")
    np.savez(tmp_path / "bad3.npz", point_map=pm, K=np.ones(5))
    with pytest.raises(ValueError, match="key 'K' has shape"):
        load_prediction(tmp_path / "bad3.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_prediction(tmp_path / "junk.npz")


def test_prediction_written_by_the_inference_writer(tmp_path):
    from gcrafter.export.npz import StreamingNpzWriter

    T, H, W = 4, 6, 8
    pm = np.random.default_rng(0).uniform(0.5, 2.0, (T, H, W, 3)).astype(np.float32)
    K = np.tile([[7.0, 7.5, 3.5, 2.5]], (T, 1)).astype(np.float32)
    with StreamingNpzWriter(tmp_path / "clip.npz", T, H, W) as w:
        w.write(0, pm[:2], np.ones((2, H, W), bool))
        w.write(2, pm[2:], np.ones((2, H, W), bool))
        w.add_array("intrinsics", K)
        w.add_array("focal", K[:, 0])
    pred = load_prediction(tmp_path / "clip.npz")
    assert np.allclose(pred.point_map, pm, rtol=1e-3) and pred.mask.all() and np.allclose(pred.K, K)


def test_load_frames_video_and_folder(tmp_path):
    rng = np.random.default_rng(0)
    frames = np.repeat(np.repeat(rng.integers(0, 255, (4, 6, 8, 3), dtype=np.uint8), 4, 1), 4, 2)  # [4, 24, 32, 3] blocks
    write_png_folder(tmp_path / "f", frames)
    assert np.array_equal(load_frames(tmp_path / "f"), frames)  # lossless PNG, RGB order kept
    write_mp4(tmp_path / "v.mp4", frames)
    vid = load_frames(tmp_path / "v.mp4")
    assert vid.shape == frames.shape and np.abs(vid.astype(int) - frames).mean() < 40
    with pytest.raises(FileNotFoundError, match="video not found"):
        load_frames(tmp_path / "missing.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no images"):
        load_frames(tmp_path / "empty")


def test_load_masks_png_video_npz(tmp_path):
    m = np.zeros((3, 16, 16), bool)
    m[:, 4:10, 5:12] = True
    write_png_folder(tmp_path / "m", m)
    assert np.array_equal(load_masks(tmp_path / "m"), m)
    write_mp4(tmp_path / "m.mp4", np.repeat(m[..., None], 3, -1).astype(np.uint8) * 255)
    assert (load_masks(tmp_path / "m.mp4") == m).mean() > 0.97
    np.savez(tmp_path / "m.npz", masks=m)
    np.save(tmp_path / "m.npy", m.astype(np.uint8))
    assert np.array_equal(load_masks(tmp_path / "m.npz"), m) and np.array_equal(load_masks(tmp_path / "m.npy"), m)


def test_load_tracks_layouts(tmp_path):
    N, T = 5, 7
    xy = np.random.default_rng(0).uniform(0, 50, (N, T, 2)).astype(np.float32)
    vis = np.random.default_rng(1).random((N, T)) > 0.3
    np.savez(tmp_path / "nt.npz", tracks=xy, visibility=vis)
    tr = load_tracks(tmp_path / "nt.npz", T)
    assert np.allclose(tr.xy, xy) and np.array_equal(tr.visible, vis) and (tr.window == -1).all()
    np.savez(tmp_path / "cotracker.npz", pred_tracks=xy.transpose(1, 0, 2)[None], pred_visibility=vis.T[None])
    tr = load_tracks(tmp_path / "cotracker.npz", T)
    assert np.allclose(tr.xy, xy) and np.array_equal(tr.visible, vis)
    xyz = np.concatenate([xy, np.ones((N, T, 1), np.float32)], -1).transpose(1, 0, 2)  # SpaTracker-like [T, N, 3]
    np.savez(tmp_path / "spa.npz", tracks=xyz)
    tr = load_tracks(tmp_path / "spa.npz", T)
    assert np.allclose(tr.xy, xy) and tr.visible.all()
    with pytest.raises(ValueError, match="neither axis matches the 9 frames"):
        load_tracks(tmp_path / "nt.npz", 9)
    np.savez(tmp_path / "bad.npz", points=xy)
    with pytest.raises(ValueError, match="expected key 'tracks'"):
        load_tracks(tmp_path / "bad.npz", T)


def test_unreadable_tracks_and_mask_files_name_the_file(tmp_path):
    np.save(tmp_path / "tracks.npy", np.zeros((5, 7, 2), np.float32))  # a bare array, not an npz with 'tracks'
    with pytest.raises(ValueError, match=r"tracks\.npy: a single array; expected an \.npz with key 'tracks'"):
        load_tracks(tmp_path / "tracks.npy", 7)
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 truncated")
    for load, what in ((lambda p: load_tracks(p, 7), "tracks"), (load_masks, "dynamic masks")):
        with pytest.raises(ValueError, match=rf"junk\.npz: not a readable \.npy/\.npz file of {what}"):
            load(tmp_path / "junk.npz")
    np.savez(tmp_path / "obj.npz", tracks=np.array([None, 1], dtype=object))
    with pytest.raises(ValueError, match=r"obj\.npz: not a readable"):
        load_tracks(tmp_path / "obj.npz", 7)
