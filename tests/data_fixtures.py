"""Training-data test fixtures: a tiny in-memory reader and shard-set builders."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np

from data_prep.build import BuildOptions, build
from data_prep.readers.base import CorruptFrame, RawFrame, Reader, SequenceRef

__all__ = ["FakeReader", "assert_mask_aware_resample", "build_fake", "fake_clip_shards", "fake_depth", "fake_K"]


def fake_K(height: int, width: int) -> np.ndarray:
    """Intrinsics of the fake camera (slightly off-centre principal point)."""
    return np.array([0.8 * width, 0.8 * width, (width - 1) / 2 + 1.5, (height - 1) / 2 - 1.0])


def fake_depth(seq: int, frame: int, height: int, width: int) -> np.ndarray:
    """A smooth, frame-dependent depth map in metres (0.5-20 m), float32 ``[H, W]``."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    z = 2.0 + seq + 0.1 * frame + 6.0 * u / width + 3.0 * (v / height) ** 2
    return z.astype(np.float32)


class FakeReader(Reader):
    """``n_seq`` sequences of ``n_frames`` frames at ``height x width``.

    ``corrupt``: ``{(seq, frame): exception}`` raised by ``load_frame``; ``empty``: frames with no valid pixel;
    ``interrupt_at``: a ``(seq, frame)`` that raises ``KeyboardInterrupt`` (a killed build); ``kill_at``: a
    ``(seq, frame)`` whose loading SIGKILLs its own process (a build worker killed for memory; only with
    ``workers > 1``). Neither is a reader option, so the shards' fingerprints ignore them.
    The top-left 3x3 pixels of every frame are invalid (a hole), and so is the depth of frame pixels whose
    ``(u + v) % 7 == 0`` (sparse holes).
    """

    name = "fake"
    metric = True
    video = True
    layout = "<root>/fake.txt"

    def __init__(self, root, split: str = "train", n_seq: int = 2, n_frames: int = 10, height: int = 30,
                 width: int = 50, video: bool = True, corrupt=None, empty=(), interrupt_at=None,
                 kill_at=None) -> None:
        super().__init__(root, split, n_seq=n_seq, n_frames=n_frames, height=height, width=width)
        self.n_seq, self.n_frames, self.h, self.w = n_seq, n_frames, height, width
        self.video = video
        self.corrupt = dict(corrupt or {})
        self.empty = set(empty)
        self.interrupt_at = interrupt_at
        self.kill_at = kill_at
        self.options["video"] = video

    def check_layout(self) -> None:
        self.require(self.root / "fake.txt")

    def sequences(self) -> list[SequenceRef]:
        return [SequenceRef(f"seq.{i}", list(range(self.n_frames)), self.video, {"i": i}) for i in range(self.n_seq)]

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        i, f = seq.extra["i"], int(frame_id)
        if (i, f) == self.interrupt_at:
            raise KeyboardInterrupt("simulated kill")
        if (i, f) == self.kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        if (i, f) in self.corrupt:
            raise self.corrupt[(i, f)]
        depth = fake_depth(i, f, self.h, self.w)
        v, u = np.mgrid[0 : self.h, 0 : self.w]
        mask = (u + v) % 7 != 0
        mask[:3, :3] = False
        if (i, f) in self.empty:
            mask[:] = False
        rgb = np.stack([(u * 5 + f) % 256, (v * 7 + i * 40) % 256, ((u + v) * 3) % 256], -1).astype(np.uint8)
        return RawFrame(rgb=rgb, depth=depth, mask=mask, K=fake_K(self.h, self.w), frame_id=frame_id)


def make_root(tmp: Path) -> Path:
    root = tmp / "raw"
    root.mkdir(parents=True, exist_ok=True)
    (root / "fake.txt").write_text("fake dataset\n")
    return root


def build_fake(tmp: Path, out: Path | None = None, opts: BuildOptions | None = None, **reader_kw):
    """Build shards of a :class:`FakeReader` into ``out`` (default ``tmp / "shards"``); returns the result."""
    reader = FakeReader(make_root(tmp), **reader_kw)
    opts = opts or BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, progress=False)
    return build(reader, out or tmp / "shards", opts)


def fake_clip_shards(tmp: Path, n_seq: int) -> Path:
    """``<tmp>/shards/fake``: ``n_seq`` sequences x 8 frames (24x40 stored at 16x32), clips of 4, 8 frames a
    shard; returns the shard root."""
    opts = BuildOptions(clip_len=4, height=16, width=32, shard_frames=8, progress=False)
    build_fake(tmp, out=tmp / "shards", opts=opts, n_seq=n_seq, n_frames=8, height=24, width=40)
    return tmp / "shards"


CorruptFrame = CorruptFrame  # re-exported for tests


def assert_mask_aware_resample(out: np.ndarray, z: np.ndarray, valid: np.ndarray, crop, rtol: float = 3e-4,
                               atol: float = 0.0, max_rel_spread: float = 0.05) -> None:
    """``out [h, w]`` (0 = invalid) is ``z [H, W]`` (valid where ``valid``) resampled by ``crop`` with the
    mask-aware rule, computed here from scratch: valid exactly where the input pixel nearest to the output
    centre is; bilinear at the centre's input position where its 2x2 samples are valid and within
    ``max_rel_spread`` of each other; within ``max_rel_spread`` of the nearest sample elsewhere."""
    H, W = z.shape
    z = np.where(valid, z, 0.0).astype(np.float64)
    y = (np.arange(crop.out_h) + crop.y0 + 0.5) * H / crop.resized_h - 0.5  # [h] input row of each centre
    x = (np.arange(crop.out_w) + crop.x0 + 0.5) * W / crop.resized_w - 0.5  # [w]
    near = z[np.ix_(np.clip(np.floor(y + 0.5 + 1e-9), 0, H - 1).astype(int),
                    np.clip(np.floor(x + 0.5 + 1e-9), 0, W - 1).astype(int))]  # [h, w]
    y, x = np.clip(y, 0, H - 1), np.clip(x, 0, W - 1)
    r0, c0 = np.floor(y).astype(int), np.floor(x).astype(int)
    wy, wx = (y - r0)[:, None], (x - c0)[None, :]
    r1, c1 = np.where(wy[:, 0] > 0, np.minimum(r0 + 1, H - 1), r0), np.where(wx[0] > 0, np.minimum(c0 + 1, W - 1), c0)
    quad = np.stack([z[np.ix_(r, c)] for r in (r0, r1) for c in (c0, c1)])  # [4, h, w]
    bilinear = (1 - wy) * ((1 - wx) * quad[0] + wx * quad[1]) + wy * ((1 - wx) * quad[2] + wx * quad[3])
    lo, hi = quad.min(0), quad.max(0)
    smooth = (lo > 0) & (hi - lo <= max_rel_spread * lo)
    np.testing.assert_array_equal(out > 0, near > 0, err_msg="validity is not the nearest sample's")
    np.testing.assert_allclose(out[smooth], bilinear[smooth], rtol=rtol, atol=atol, err_msg="smooth: not bilinear")
    edge = ~smooth & (near > 0)
    assert np.all(np.abs(out[edge] - near[edge]) <= max_rel_spread * near[edge] * (1 + rtol) + atol), \
        "an edge pixel is not on its nearest sample's surface"
