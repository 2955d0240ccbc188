"""Streaming (two passes, window by window) vs the whole-video method; bounded buffers; prior calls."""

from __future__ import annotations

import pytest
import torch

from gcrafter.pipeline import InferenceOptions, TensorSource, VideoFileSource
from tests.pipeline_fixtures import (  # noqa: F401
    ContentPrior,
    CountingPrior,
    determ_pipe,
    read_all_frames,
    smooth_video,
    tiny_dirs,
    write_mp4,
)

KW = dict(height=32, width=32, window_size=4, overlap=2, decode_chunk_size=3)


def test_streamed_two_pass_matches_whole_video(determ_pipe):  # noqa: F811
    video = smooth_video(7, 24, 40, seed=2)
    prior = ContentPrior()
    whole_pts, whole_mask = determ_pipe(video, prior, force_fixed_focal=True, progress=False, **KW)
    opts = InferenceOptions(**{k: v for k, v in KW.items() if k != "window_size"}, window_size=4,
                            force_fixed_focal=True, whole_video=False, prior_cache="disk", progress=False)
    counting = CountingPrior()
    chunks = list(determ_pipe.iter_results(TensorSource(video), counting, opts))
    assert [c.start for c in chunks] == [0, 3, 6]  # decode chunks, in order
    assert counting.frames == 7  # disk cache: the prior runs once per frame
    assert determ_pipe.max_buffered_frames <= 4 + 3  # one window plus one encode chunk
    pts, mask = torch.cat([c.points for c in chunks]), torch.cat([c.mask for c in chunks])
    # streamed statistics (mean depth, focal) are float64 sums instead of one float32 reduction
    torch.testing.assert_close(pts, whole_pts, rtol=2e-5, atol=2e-5)
    assert torch.equal(mask, whole_mask)
    nf = torch.cat([c.nf for c in chunks])
    assert torch.equal(nf, nf[:1].expand(7, 2))  # one focal for the video


def test_recomputed_prior_matches_disk_cache_per_frame_focal(determ_pipe):  # noqa: F811
    video = smooth_video(5, 24, 40, seed=3)
    base = InferenceOptions(height=32, width=32, window_size=3, overlap=1, decode_chunk_size=2,
                            force_fixed_focal=False, whole_video=False, progress=False)
    counting = CountingPrior()
    a = determ_pipe.infer(TensorSource(video), counting, InferenceOptions(**{**base.__dict__, "prior_cache": "recompute"}))
    assert counting.frames == 10  # first pass statistics, second pass maps
    b = determ_pipe.infer(TensorSource(video), ContentPrior(), InferenceOptions(**{**base.__dict__, "prior_cache": "disk"}))
    assert torch.equal(a.points, b.points) and torch.equal(a.mask, b.mask)
    kept = CountingPrior()
    c = determ_pipe.infer(TensorSource(video), kept, base)  # default "auto": the first pass's prior kept in memory
    assert kept.frames == 5
    assert torch.equal(a.points, c.points) and torch.equal(a.mask, c.mask)
    assert float(a.nf[:, 0].max() - a.nf[:, 0].min()) > 0  # per-frame focal


@pytest.mark.slow
def test_one_window_video_file_is_exactly_the_whole_video_method(determ_pipe, tmp_path):  # noqa: F811
    mp4 = write_mp4(tmp_path / "short.mp4", smooth_video(4, 24, 40, seed=4))
    frames = read_all_frames(mp4)
    prior = CountingPrior()
    res = determ_pipe.infer(VideoFileSource(mp4), prior, InferenceOptions(**KW, progress=False))
    assert prior.frames == 4  # one pass
    pts, mask = determ_pipe(frames, ContentPrior(), progress=False, **KW)
    assert torch.equal(res.points, pts) and torch.equal(res.mask, mask)
