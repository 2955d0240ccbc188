"""gcrafter-view: arguments and inputs checked before any server starts; the viser scene follows the controls."""

from __future__ import annotations

import numpy as np
import pytest

from gcrafter.cli import view
from gcrafter.viewer import check_inputs, frame_points, load_frame_clouds, load_pose_scene
from gcrafter.viewer.scene import world_points
from tests.viewer_fixtures import write_frames, write_poses, write_result


@pytest.fixture()
def clip(tmp_path):
    return write_result(tmp_path, 4, 24, 32), write_frames(tmp_path, 4, 24, 32), write_poses(tmp_path, 4, 24, 32)


def _run(argv, capsys, monkeypatch):
    started = []
    monkeypatch.setattr(view, "serve", lambda *a, **k: started.append(a))
    try:
        rc = view.main([str(a) for a in argv])
    except SystemExit as e:  # argparse
        rc = e.code
    return rc, capsys.readouterr().err, started


@pytest.mark.parametrize("case,message", [
    ("missing", "no such file"),
    ("not_npz", "not a readable .npz"),
    ("no_points", "missing key 'point_map'"),
    ("video_length", "--video"),
    ("poses_folder", "--poses"),
    ("poses_length", "--poses"),
    ("poses_ply", "points_static.ply: truncated PLY"),
    ("poses_scale", "'depth_scale' has shape [3]; expected [4]"),
    ("port", "--port"),
    ("stride", "--stride"),
    ("fps", "--fps"),
])
def test_bad_arguments_stop_before_the_server(tmp_path, clip, capsys, monkeypatch, case, message):
    npz, video, poses = clip
    argv = [npz]
    if case == "missing":
        argv = [tmp_path / "nope.npz"]
    elif case == "not_npz":
        (tmp_path / "bad.npz").write_text("hello")
        argv = [tmp_path / "bad.npz"]
    elif case == "no_points":
        np.savez(tmp_path / "other.npz", depth=np.ones((2, 3, 4)))
        argv = [tmp_path / "other.npz"]
    elif case == "video_length":
        argv += ["--video", write_frames(tmp_path / "short", 3, 24, 32)]
    elif case == "poses_folder":
        argv += ["--poses", tmp_path / "frames"]
    elif case == "poses_length":
        argv = [write_result(tmp_path / "longer", 5, 24, 32), "--poses", poses, "--video", write_frames(tmp_path / "l", 5, 24, 32)]
    elif case == "poses_ply":
        ply = poses / "points_static.ply"
        ply.write_bytes(ply.read_bytes()[:-10])
        argv += ["--poses", poses]
    elif case == "poses_scale":
        z = dict(np.load(poses / "poses.npz"))
        np.savez(poses / "poses.npz", **z, depth_scale=np.ones(3))
        argv += ["--poses", poses]
    elif case == "port":
        argv += ["--port", "70000"]
    elif case == "stride":
        argv += ["--stride", "0"]
    elif case == "fps":
        argv += ["--fps", "nan"]
    rc, err, started = _run(argv, capsys, monkeypatch)
    assert rc == 2 and not started
    lines = [line for line in err.strip().splitlines() if line.startswith("gcrafter-view")]
    assert len(lines) == 1 and lines[0].startswith("gcrafter-view: error:") and message in lines[0], err
    assert err.strip().splitlines()[-1] == lines[0], err


def test_good_arguments_reach_the_server(clip, capsys, monkeypatch):
    npz, video, poses = clip
    rc, err, started = _run([npz, "--video", video, "--poses", poses, "--max-points", "800"], capsys, monkeypatch)
    assert rc == 0 and len(started) == 1
    args, inputs, stride = started[0][:3]
    assert args.host == "127.0.0.1" and stride == 2  # 4 frames of 12 x 16 points <= 800 (stride 1 keeps 3072)
    assert inputs.num_frames == 4 and inputs.video is not None and inputs.poses == poses


def test_address_line_says_who_can_connect():
    assert "local connections only" in view._address_line("127.0.0.1", 8080)
    assert "--host 0.0.0.0" in view._address_line("127.0.0.1", 8080)
    assert "reachable from the network" in view._address_line("0.0.0.0", 8080)


def test_viewer_scene_follows_the_controls(clip):
    viser = pytest.importorskip("viser")
    from gcrafter.viewer.app import CAMERA_SPACE, WORLD_SPACE, Viewer

    npz, video, poses = clip
    inputs = check_inputs(npz, video, poses)
    clouds = load_frame_clouds(inputs, stride=1)
    pose_scene = load_pose_scene(poses, 4, 24, 32, 10**6, 10**6)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        v = Viewer(server, clouds, pose_scene, inputs.K, fps=10)
        assert v.space.value == WORLD_SPACE and v.fused.visible and not v.cloud.visible
        assert len(v.trajectory) == 4 and all(h.visible for h in v.trajectory)
        v.frame.value = 2
        np.testing.assert_allclose(v.current.position, [0.2, 0, 0])
        np.testing.assert_array_equal(v.dynamic.points, pose_scene.dynamic_at(2)[0].astype(v.dynamic.points.dtype))
        v.frame_in_world.value = True  # the current frame's points, placed as the fused cloud was
        assert v.cloud.visible
        want_w = world_points(clouds, pose_scene, 2, 1, 0.05, 100.0)[0]
        np.testing.assert_array_equal(v.cloud.points, want_w.astype(v.cloud.points.dtype))
        v.frame_in_world.value = False
        v.space.value = CAMERA_SPACE
        want, cols = frame_points(clouds, 2, 1, 0.05, 100.0)
        assert v.cloud.visible and not v.fused.visible and not any(h.visible for h in v.trajectory)
        assert v.cloud.points.shape == want.shape
        np.testing.assert_array_equal(v.cloud.colors, cols)
        np.testing.assert_allclose(v.current.position, 0)
        v.stride.value = 2
        assert len(v.cloud.points) == len(frame_points(clouds, 2, 2, 0.05, 100.0)[0])
        np.testing.assert_allclose(v.cloud.point_size, 2 * v.base_size)
    finally:
        server.stop()


def test_a_damaged_result_ends_with_one_line(tmp_path, capsys):
    """The headers are fine, the data is not (bit rot): the load fails after the server started, still as one
    line naming the file and the key, exit code 2."""
    pytest.importorskip("viser")
    npz = write_result(tmp_path, 4, 24, 32)
    data = bytearray(npz.read_bytes())
    data[len(data) // 3 : len(data) // 3 + 8] = b"\xff" * 8  # inside point_map.npy: a bad CRC
    npz.write_bytes(bytes(data))
    assert view.main([str(npz), "--port", "0", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("gcrafter-view: error: ") and "clip.npz: array 'point_map' is damaged" in err[-1], err
