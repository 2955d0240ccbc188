"""The procedural ``synthetic`` source: determinism, exact geometry, shards with poses."""

from __future__ import annotations

import hashlib
import json
import time

import numpy as np
import torch
import webdataset as wds

from data_prep.__main__ import main as data_prep_main
from data_prep.shards.codec import decode_depth, decode_depth_png
from data_prep.synthetic import IDS, SyntheticReader, camera_at, make_scene, render_frame, render_sequence
from gcrafter.geometry import depth_to_points

H, W = 48, 96


def _world_points(depth: np.ndarray, K: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    cam = depth_to_points(torch.from_numpy(depth.astype(np.float64)), torch.from_numpy(K)).numpy()  # [H, W, 3]
    return cam @ c2w[:3, :3].T + c2w[:3, 3]


def test_render_is_deterministic_and_seed_dependent():
    a, pa = render_sequence(3, 1, 3, H, W)
    b, pb = render_sequence(3, 1, 3, H, W)
    c, _ = render_sequence(4, 1, 3, H, W)
    assert all((x.rgb == y.rgb).all() and (x.depth == y.depth).all() for x, y in zip(a, b))
    assert np.array_equal(pa, pb)
    assert not np.array_equal(a[0].depth, c[0].depth)
    assert not np.array_equal(render_sequence(3, 1, 1, H, W, split="val")[0][0].depth, a[0].depth)


def test_geometry_is_exact_planes_spheres_and_sky():
    for index in range(3):
        scene = make_scene(0, index)
        for t in (0, 7):
            c2w, K = camera_at(scene, t, H, W)
            r = render_frame(scene, c2w, K, H, W)
            P = _world_points(r["depth"], K, c2w)
            ground = r["ids"] == IDS["ground"]
            assert ground.any()
            # depth is planar z: back-projected ground pixels lie on the plane y = 0
            np.testing.assert_allclose(P[ground][:, 1], 0.0, atol=2e-5 * r["depth"][ground].max())
            np.testing.assert_allclose(P[r["mask"]], r["points"][r["mask"]], rtol=1e-5, atol=1e-4)
            sky = r["ids"] == IDS["sky"]
            assert (~r["mask"][sky]).all() and (r["depth"][sky] == 0).all() and r["mask"][~sky].all()
            for c, rad in zip(scene.sphere_c, scene.sphere_r):
                on = r["mask"] & (np.abs(np.linalg.norm(r["points"] - c, axis=-1) - rad) < 1e-6)
                if on.any():
                    d = np.linalg.norm(P[on] - c, axis=-1)
                    np.testing.assert_allclose(d, rad, atol=1e-4)
        # the camera moves smoothly and its focal length varies
        poses = np.stack([camera_at(scene, t, H, W)[0] for t in range(10)])
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        assert steps.max() < 0.5 and steps.min() > 0
        focals = [camera_at(scene, t, H, W)[1][0] for t in range(10)]
        assert np.ptp(focals) > 0
        R = poses[0, :3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) > 0


def test_synthetic_command_writes_shards_with_poses(tmp_path):
    t = time.perf_counter()
    rc = data_prep_main(["synthetic", "--out", str(tmp_path), "--sequences", "2", "--frames", "3",
                         "--val-sequences", "1", "--height", str(H), "--width", str(W), "--no-progress"])
    assert rc == 0 and time.perf_counter() - t < 30
    folder = tmp_path / "synthetic"
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["splits"]["train"]["totals"]["frames"] == 6 and manifest["splits"]["val"]["totals"]["frames"] == 3
    samples = list(wds.DataPipeline(wds.SimpleShardList(sorted(str(p) for p in folder.glob("train-*.tar"))),
                                    wds.tarfile_to_samples()))
    meta = json.loads(samples[1]["meta.json"])
    assert meta["dataset"] == "synthetic" and meta["sequence"] == "scene_0001" and len(meta["poses"]) == 3
    # decoded shard depth + stored K + stored pose: ground points still on y = 0 (codec precision)
    frames, poses = render_sequence(0, 1, 3, H, W)
    np.testing.assert_allclose(np.array(meta["poses"]), poses, atol=1e-12)
    scene = make_scene(0, 1)
    for i in range(3):
        z = decode_depth(decode_depth_png(samples[1][f"{i:03d}.depth.png"]), *meta["depth_range"])
        r = render_frame(scene, poses[i], np.array(meta["K"][i]), H, W)
        assert ((z > 0) == r["mask"]).all()
        P = _world_points(z, np.array(meta["K"][i]), np.array(meta["poses"][i]))
        g = r["ids"] == IDS["ground"]
        assert np.abs(P[g][:, 1]).max() < 2e-4 * z[g].max()
    # same seed, same bytes
    again = tmp_path / "again"
    data_prep_main(["synthetic", "--out", str(again), "--sequences", "2", "--frames", "3", "--val-sequences", "1",
                    "--height", str(H), "--width", str(W), "--no-progress"])
    for p in folder.glob("*.tar"):
        assert hashlib.sha256(p.read_bytes()).digest() == hashlib.sha256((again / "synthetic" / p.name).read_bytes()).digest()


def test_reader_interface():
    r = SyntheticReader(sequences=2, frames=4, seed=1, height=H, width=W)
    r.check_layout()
    seqs = r.sequences()
    assert [s.name for s in seqs] == ["scene_0000", "scene_0001"] and seqs[0].frame_ids == [0, 1, 2, 3]
    f = r.load_frame(seqs[1], 2)
    assert f.rgb.shape == (H, W, 3) and f.depth.dtype == np.float32 and 0 < f.mask.mean() <= 1
    assert len(r.clip_meta(seqs[1], [0, 1])["poses"]) == 2
