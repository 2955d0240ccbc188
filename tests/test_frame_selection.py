"""A ``gcrafter-infer --process-stride`` result knows its frames: the disparity video plays at the kept frames'
rate, and the viewer and the pose tool read the same frames of the original video."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gcrafter.cli import infer
from gcrafter.export import PredictionError, frame_selection
from gcrafter.poses.io import load_frames, load_masks
from gcrafter.viewer.load import check_inputs
from tests.pipeline_fixtures import read_all_frames, smooth_video, tiny_dirs, write_mp4  # noqa: F401

COMMON = ["--variant", "determ", "--prior", "flat", "--device", "cpu", "--quiet", "--decode-chunk-size", "3",
          "--height", "32", "--width", "32", "--ply-every", "0"]


def test_strided_result_plays_at_its_rate_and_opens_with_its_video(tmp_path, tiny_dirs):  # noqa: F811
    mp4 = write_mp4(tmp_path / "clip.mp4", smooth_video(7, 24, 40, seed=3), fps=10.0)
    out = tmp_path / "out"
    rc = infer.main([str(mp4), "--out", str(out), "--model-dir", str(tiny_dirs[0]), "--svd-dir", str(tiny_dirs[1]),
                     "--process-stride", "2", "--process-length", "3", *COMMON])
    assert rc == 0
    result = out / "clip.npz"
    assert np.load(result)["point_map"].shape[0] == 3
    assert frame_selection(result) == (2, 3)
    cap = cv2.VideoCapture(str(out / "clip_disp.mp4"))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)  # 10 fps, every 2nd frame
    cap.release()
    # the viewer and the pose tool take the original video: frames 0, 2, 4 of its 7
    inputs = check_inputs(result, mp4)
    assert inputs.video.count() == 3 and inputs.video.fps == pytest.approx(5.0)
    frames = load_frames(mp4, selection=frame_selection(result))
    np.testing.assert_array_equal(frames, read_all_frames(mp4)[[0, 2, 4]].permute(0, 2, 3, 1).mul(255).round()
                                  .byte().numpy())
    masks = tmp_path / "masks"
    masks.mkdir()
    for t in range(7):
        cv2.imwrite(str(masks / f"{t:03d}.png"), np.full((24, 40), 255 * (t % 2), np.uint8))
    assert not load_masks(masks, selection=(2, 3)).any()  # the even frames: all static
    # a result without the keys (released run.py) holds every frame
    np.savez(tmp_path / "released.npz", point_map=np.ones((7, 24, 40, 3), np.float16))
    assert frame_selection(tmp_path / "released.npz") == (1, -1)
    assert check_inputs(tmp_path / "released.npz", mp4).video.count() == 7
    with pytest.raises(ValueError, match="process-stride 2"):  # a video that does not hold the result's frames
        check_inputs(result, write_mp4(tmp_path / "short.mp4", smooth_video(3, 24, 40), fps=10.0))
    np.savez(tmp_path / "bad.npz", point_map=np.ones((3, 24, 40, 3), np.float16), process_stride=np.int32(0),
             process_length=np.int32(3))
    with pytest.raises(PredictionError, match="process_stride"):
        frame_selection(tmp_path / "bad.npz")
