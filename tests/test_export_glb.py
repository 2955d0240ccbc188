"""GLB exports round-trip through trimesh: same points (count, order, positions) and colours (stored linear, as
glTF's COLOR_0 is), camera frusta."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from gcrafter.cli import infer
from gcrafter.export import GLTF_FROM_OPENCV, read_ply, srgb_to_linear_uint8, valid_points, write_glb
from gcrafter.export.frusta import frustum_segments
from gcrafter.export.glb import FRUSTUM_COLOR
from gcrafter.poses.fusion import fuse_point_maps
from gcrafter.poses.writers import write_reconstruction
from tests.pipeline_fixtures import smooth_video, tiny_dirs, write_mp4  # noqa: F401
from tests.viewer_fixtures import FOCAL, camera_path, frames, point_maps, scene_depth


def _points_node(scene: trimesh.Scene):
    cloud = scene.geometry["points"]
    transform, _ = scene.graph.get("points")
    return np.asarray(cloud.vertices), np.asarray(cloud.colors)[:, :3], transform


def _color_0(path, mesh: str) -> np.ndarray:
    """The ``COLOR_0`` values ``[N, 3]`` of the first primitive of ``mesh``, read from the GLB's own chunks (trimesh
    does not load the colours of lines)."""
    raw = path.read_bytes()
    n = int.from_bytes(raw[12:16], "little")
    doc, binary = json.loads(raw[20 : 20 + n]), raw[28 + n :]
    prim = next(m for m in doc["meshes"] if m["name"] == mesh)["primitives"][0]
    acc = doc["accessors"][prim["attributes"]["COLOR_0"]]
    view = doc["bufferViews"][acc["bufferView"]]
    assert acc["componentType"] == 5121 and acc["normalized"]  # unsigned byte, normalised
    width = {"VEC3": 3, "VEC4": 4}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, np.uint8, acc["count"] * width, start).reshape(-1, width)[:, :3]


def test_glb_round_trip_points_and_colours(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(3, 7, 9, 3)).astype(np.float32) + [0, 0, 5]
    pts[0, 0, 0] = np.nan  # dropped like in the PLY
    cols = rng.integers(0, 256, (3, 7, 9, 3), dtype=np.uint8)
    mask = rng.random((3, 7, 9)) > 0.3
    n = write_glb(tmp_path / "c.glb", pts, cols, mask)
    want_p, want_c = valid_points(pts, cols, mask)
    assert n == len(want_p) == int((mask & np.isfinite(pts).all(-1)).sum())
    got_p, got_c, transform = _points_node(trimesh.load(tmp_path / "c.glb"))
    assert len(got_p) == n
    np.testing.assert_array_equal(got_p.astype(np.float32), want_p)
    np.testing.assert_array_equal(got_c, srgb_to_linear_uint8(want_c))
    np.testing.assert_array_equal(transform, GLTF_FROM_OPENCV)  # shown y-up in glTF viewers
    assert [p.name for p in tmp_path.iterdir()] == ["c.glb"]  # no temporary file left
    # float colours in [0, 1] are read as the PLY reads them
    write_glb(tmp_path / "f.glb", pts[0], cols[0] / 255.0)
    np.testing.assert_array_equal(_points_node(trimesh.load(tmp_path / "f.glb"))[1],
                                  srgb_to_linear_uint8(valid_points(pts[0], cols[0])[1]))


def test_glb_vertex_colours_are_linear_as_gltf_defines_them(tmp_path):
    """glTF 2.0 COLOR_0 is linear light: a viewer encodes it to sRGB for the screen, so the video's sRGB bytes
    written as they are come out paler. Stored values follow the sRGB transfer function (IEC 61966-2-1)."""
    srgb = np.array([[0, 10, 128], [188, 200, 255], [255, 110, 20]], np.uint8)
    write_glb(tmp_path / "c.glb", np.ones((3, 3)) + np.arange(3)[:, None], srgb,
              c2w=np.eye(4)[None], K=np.array([10.0, 10.0, 1.5, 1.5]), image_size=(4, 4))
    scene = trimesh.load(tmp_path / "c.glb")
    c = srgb / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    got = _points_node(scene)[1]
    np.testing.assert_array_equal(got, _color_0(tmp_path / "c.glb", "points"))
    np.testing.assert_allclose(got, linear * 255, atol=0.5 + 1e-9)
    assert got[0, 2] == 55 and got[1, 0] == 128 and got[1, 2] == 255 and got[0, 0] == 0
    frustum = np.unique(_color_0(tmp_path / "c.glb", "cameras"), axis=0)
    np.testing.assert_array_equal(frustum, srgb_to_linear_uint8(np.array([FRUSTUM_COLOR], np.uint8)))


def test_glb_cameras_and_empty_inputs(tmp_path):
    c2w = camera_path(3)
    K = np.array([FOCAL, FOCAL, 15.5, 11.5])
    n = write_glb(tmp_path / "s.glb", np.ones((4, 3)), None, c2w=c2w, K=K, image_size=(24, 32), frustum_size=0.5)
    scene = trimesh.load(tmp_path / "s.glb")
    assert n == 4 and set(scene.geometry) == {"points", "cameras"}
    lines = scene.geometry["cameras"]
    seg = frustum_segments(c2w, K, 24, 32, 0.5).reshape(-1, 3)  # [3 * 8 * 2, 3]
    assert {tuple(v) for v in np.round(lines.vertices, 5)} == {tuple(v) for v in np.round(seg, 5)}
    assert write_glb(tmp_path / "none.glb", np.ones((2, 3)), mask=np.zeros(2, bool)) == 0
    assert not (tmp_path / "none.glb").exists()
    with pytest.raises(ValueError, match="K"):
        write_glb(tmp_path / "x.glb", np.ones((2, 3)), c2w=c2w)


def test_poses_writer_glb_matches_the_static_ply(tmp_path):
    T, H, W = 4, 24, 32
    z = scene_depth(T, H, W)
    _, mask = point_maps(T, H, W)
    K = np.tile([FOCAL, FOCAL, (W - 1) / 2, (H - 1) / 2], (T, 1))
    cloud = fuse_point_maps(z, mask, camera_path(T), K, frames(T, H, W), voxel=0.05, progress=False)
    paths = write_reconstruction(tmp_path, camera_path(T), K, frames(T, H, W), cloud, shared_camera=True, glb=True)
    scene = trimesh.load(paths["glb"])
    ply = read_ply(paths["static_ply"])
    got_p, got_c, _ = _points_node(scene)
    np.testing.assert_array_equal(got_p.astype(np.float32), np.stack([ply["x"], ply["y"], ply["z"]], -1))
    np.testing.assert_array_equal(got_c, srgb_to_linear_uint8(np.stack([ply["red"], ply["green"], ply["blue"]], -1)))
    assert len(scene.geometry["cameras"].vertices) == T * 8 * 2


@pytest.mark.slow
def test_infer_glb_every_k_frames_like_the_ply(tmp_path, tiny_dirs, capsys):  # noqa: F811
    mp4 = write_mp4(tmp_path / "clip.mp4", smooth_video(3, 24, 40, seed=5))
    out = tmp_path / "out"
    rc = infer.main([str(mp4), "--out", str(out), "--model-dir", str(tiny_dirs[0]), "--svd-dir", str(tiny_dirs[1]),
                     "--height", "32", "--width", "32", "--ply-every", "2", "--glb", "--variant", "determ",
                     "--prior", "flat", "--device", "cpu", "--quiet", "--no-disparity-video"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [p.rsplit("/", 1)[1] for p in summary["outputs"]["glb"]] == ["clip_000000.glb", "clip_000002.glb"]
    for ply, glb in zip(summary["outputs"]["ply"], summary["outputs"]["glb"]):
        v = read_ply(ply)
        got_p, got_c, _ = _points_node(trimesh.load(glb))
        np.testing.assert_array_equal(got_p.astype(np.float32), np.stack([v["x"], v["y"], v["z"]], -1))
        np.testing.assert_array_equal(got_c, srgb_to_linear_uint8(np.stack([v["red"], v["green"], v["blue"]], -1)))


def test_infer_glb_needs_ply_every(capsys):
    with pytest.raises(SystemExit) as e:
        infer.main(["clip.mp4", "--out", "o", "--tiny-random", "--ply-every", "0", "--glb"])
    assert e.value.code == 2 and "--glb" in capsys.readouterr().err


@pytest.mark.slow
def test_poses_cli_glb(tmp_path, capsys):
    from gcrafter.cli.poses import main as poses_main
    from tests.poses_fixtures import clip
    from tests.poses_fixtures import write_mp4 as write_clip_mp4

    c = clip("shake", 8)
    np.savez(tmp_path / "pred.npz", point_map=c.point_map.astype(np.float16), mask=c.mask)
    write_clip_mp4(tmp_path / "clip.mp4", c.frames)
    out = tmp_path / "out"
    assert poses_main([str(tmp_path / "pred.npz"), str(tmp_path / "clip.mp4"), "--out", str(out), "--glb",
                       "--no-images", "--no-dynamic-ply", "--quiet"]) == 0
    scene = trimesh.load(out / "scene.glb")
    ply = read_ply(out / "points_static.ply")
    got_p, got_c, _ = _points_node(scene)
    assert len(got_p) == len(ply) > 0
    np.testing.assert_array_equal(got_c, srgb_to_linear_uint8(np.stack([ply["red"], ply["green"], ply["blue"]], -1)))
    assert len(scene.geometry["cameras"].vertices) == 8 * 16
    assert json.loads((out / "report.json").read_text())["outputs"]["glb"] == str(out / "scene.glb")
