"""Frame sources: mp4 read by cv2 in chunks, frame folders, stride/length, bad inputs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from gcrafter.pipeline.sources import (
    DownsampledSource,
    FrameFolderSource,
    InputError,
    TensorSource,
    VideoFileSource,
    open_source,
)
from tests.pipeline_fixtures import read_all_frames, smooth_video, write_mp4


@pytest.fixture(scope="module")
def mp4(tmp_path_factory):
    return write_mp4(tmp_path_factory.mktemp("src") / "clip.mp4", smooth_video(11, 32, 48))


def test_video_file_chunks_and_stride(mp4):
    src = VideoFileSource(mp4)
    assert (src.count(), src.height, src.width, src.name) == (11, 32, 48, "clip")
    assert src.fps == pytest.approx(24.0)
    chunks = list(src.chunks(4))
    assert [c.shape[0] for c in chunks] == [4, 4, 3]
    all_frames = torch.cat(chunks)
    assert torch.equal(all_frames, read_all_frames(mp4))  # two passes give the same frames
    assert torch.equal(torch.cat(list(src.chunks(4))), all_frames)
    strided = VideoFileSource(mp4, process_stride=3, process_length=3)
    assert strided.count() == 3
    assert torch.equal(torch.cat(list(strided.chunks(2))), all_frames[0:9:3])
    picked = src.frames_at([0, 5, 10])
    assert sorted(picked) == [0, 5, 10] and torch.equal(picked[5], all_frames[5])


def test_frame_folder_natural_order(tmp_path):
    video = smooth_video(12, 16, 20)
    for t in range(12):
        rgb = (video[t].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        cv2.imwrite(str(tmp_path / f"frame_{t}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    (tmp_path / "notes.txt").write_text("ignored")
    src = open_source(tmp_path, process_stride=2)
    assert isinstance(src, FrameFolderSource) and src.count() == 6
    got = torch.cat(list(src.chunks(4)))
    assert torch.equal(got, video[::2])  # frame_10 after frame_8, not after frame_1


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="no such"):
        open_source(tmp_path / "missing.mp4")
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(InputError, match="broken.mp4"):
        open_source(bad)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="zero frames"):
        open_source(empty)
    (empty / "a.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="a.png"):
        open_source(empty)
    with pytest.raises(InputError, match="process-stride"):
        VideoFileSource(bad, process_stride=0)


def test_mixed_frame_sizes_are_named(tmp_path):
    cv2.imwrite(str(tmp_path / "0.png"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "1.png"), np.zeros((8, 10, 3), np.uint8))
    with pytest.raises(InputError, match="1.png"):
        list(open_source(tmp_path).chunks(4))


def test_tensor_and_downsampled_sources():
    frames = smooth_video(5, 30, 60)
    src = DownsampledSource(TensorSource(frames), 3.0)
    assert (src.height, src.width, src.count()) == (10, 20, 5)
    assert torch.cat(list(src.chunks(2))).shape == (5, 3, 10, 20)
    with pytest.raises(InputError, match="zero frames"):
        TensorSource(frames[:0])
