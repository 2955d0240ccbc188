"""``gcrafter-poses`` end to end on a rendered clip: outputs, accuracy, external tracks, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcrafter.cli.poses import main
from gcrafter.poses.synthetic import gt_tracks
from gcrafter.poses.tracks import make_windows
from tests.poses_fixtures import (
    clip,
    one_thread,  # noqa: F401
    pose_errors,
    qvec_to_rotmat,
    read_colmap_cameras,
    read_colmap_images,
    read_ply,
    relative_gt,
    write_mp4,
    write_png_folder,
)

pytestmark = pytest.mark.usefixtures("one_thread")
T = 16


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("poses_cli")
    c = clip("shake", T)
    np.savez(d / "pred.npz", point_map=c.point_map.astype(np.float16), mask=c.mask)
    write_mp4(d / "clip.mp4", c.frames)
    write_png_folder(d / "masks", c.dynamic)
    return d, c


def _colmap_c2w(folder):
    imgs = read_colmap_images(folder / "images.txt")
    out = []
    for i in sorted(imgs):
        w2c = np.eye(4)
        w2c[:3, :3], w2c[:3, 3] = qvec_to_rotmat(imgs[i]["q"]), imgs[i]["t"]
        out.append(np.linalg.inv(w2c))
    return np.stack(out)


def test_cli_video_and_dynamic_masks(inputs, capsys):
    d, c = inputs
    out = d / "out"
    rc = main([str(d / "pred.npz"), str(d / "clip.mp4"), "--out", str(out), "--dynamic-masks", str(d / "masks"),
               "--max-corners", "150", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert "16 cameras" in capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    assert rep["frames"] == T and rep["track_source"] == "lk" and rep["intrinsics_source"] == "shared fit"
    cams = read_colmap_cameras(out / "sparse/0/cameras.txt")
    assert len(cams) == 1 and np.allclose(cams[1]["params"], [c.K[0], c.K[1], c.K[2] + 0.5, c.K[3] + 0.5], rtol=2e-3)
    c2w_colmap = _colmap_c2w(out / "sparse/0")
    c2w_npz = np.load(out / "poses.npz")["c2w"]
    assert np.allclose(c2w_colmap, c2w_npz, atol=1e-6)  # both exports describe the same cameras
    rot, trans = pose_errors(c2w_npz, relative_gt(c))
    assert rot < 1.0 and trans < 0.1, (rot, trans)
    pts, cols = read_ply(out / "points_static.ply")
    assert len(pts) == rep["static_points"] > 1000 and cols is not None
    dyn = np.load(out / "points_dynamic.npz")
    assert len(dyn["points"]) == rep["dynamic_points"] > 0 and set(np.unique(dyn["frame"])) <= set(range(T))
    assert len(list((out / "dynamic").glob("frame_*.ply"))) == T
    assert len(list((out / "images").glob("frame_*.png"))) == T
    assert json.loads((out / "poses.json").read_text())["frames"][0]["name"] == "frame_00000.png"


def test_cli_external_tracks_without_video(inputs, capsys):
    d, c = inputs
    tr = gt_tracks(c, make_windows(T, 12, 6), 60, include_dynamic=True, seed=3)
    # hand them over as whole-clip tracks (like CoTracker output); the masks remove the ball's tracks
    np.savez(d / "tracks.npz", tracks=np.nan_to_num(tr.xy), visibility=tr.visible)
    out = d / "out_tracks"
    rc = main([str(d / "pred.npz"), "--tracks", str(d / "tracks.npz"), "--dynamic-masks", str(d / "masks"),
               "--out", str(out), "--K", ",".join(str(v) for v in c.K), "--ascii-ply", "--no-dynamic-ply", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads((out / "report.json").read_text())
    assert rep["track_source"] == "external" and rep["hidden_dynamic_observations"] > 0 and rep["intrinsics_source"] == "given"
    rot, trans = pose_errors(np.load(out / "poses.npz")["c2w"], relative_gt(c))
    assert rot < 0.05 and trans < 0.005, (rot, trans)
    assert b"format ascii" in (out / "points_static.ply").read_bytes()[:60]
    assert not (out / "images").exists() and not (out / "dynamic").exists()


def test_cli_upscaled_video_is_resized(inputs, capsys, tmp_path):
    d, c = inputs
    big = np.repeat(np.repeat(c.frames, 2, 1), 2, 2)  # same aspect ratio, twice the size
    write_png_folder(tmp_path / "frames", big)
    rc = main([str(d / "pred.npz"), str(tmp_path / "frames"), "--out", str(tmp_path / "o"), "--iters", "3",
               "--max-corners", "60", "--no-images", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert read_colmap_cameras(tmp_path / "o/sparse/0/cameras.txt")[1]["width"] == 128


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing", "prediction file not found"),
        ("frames", "video has 15 frames but the prediction has 16"),
        ("aspect", "aspect ratios differ"),
        ("K", "--K expects fx,fy,cx,cy"),
        ("masks", "dynamic masks but the prediction has 16 frames"),
        ("novideo", "VIDEO is required"),
    ],
)
def test_cli_bad_inputs_give_one_line_errors(inputs, capsys, tmp_path, case, message):
    d, c = inputs
    pred, video, extra = str(d / "pred.npz"), str(d / "clip.mp4"), []
    if case == "missing":
        pred = str(tmp_path / "nope.npz")
    elif case == "frames":
        video = str(write_mp4(tmp_path / "short.mp4", c.frames[:-1]))
    elif case == "aspect":
        video = str(write_png_folder(tmp_path / "wide", np.zeros((T, 96, 256, 3), np.uint8)))
    elif case == "K":
        extra = ["--K", "1,2,3"]
    elif case == "masks":
        extra = ["--dynamic-masks", str(write_png_folder(tmp_path / "m", c.dynamic[:4]))]
    args = [pred] + ([] if case == "novideo" else [video]) + ["--out", str(tmp_path / "o"), "--quiet", *extra]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gcrafter-poses: error:") and message in err and "\n" not in err, err
