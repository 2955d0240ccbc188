"""Does the training stream realise the configured dataset mixture as shares of frames?

Builds small shards for five sources through the real builder (:func:`data_prep.build.build`): three video
datasets (long clips; 7-frame clips with a 6-frame last one; clips cut at 6 frames) and two image datasets
(one frame per sample), then draws 12000 frames per mode through ``ShardDataModule``'s training stream in
image mode (``frames_per_clip`` 4) and clip mode (``num_frames`` [2, 6]), and prints the realised share of
frames per dataset against its configured weight (clip mode leaves out image datasets, so its weights are
renormalised over the video ones). The JSON line's ``max_share_rel_error`` is the largest
``|realised - configured| / configured`` over both modes.

    python benchmarks/data_mixture.py [--frames 12000]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

from data_prep.build import BuildOptions, build
from data_prep.readers.base import RawFrame, Reader, SequenceRef
from gcrafter.data import ShardDataModule

H, W = 16, 32
# name: (video, sequences, frames per sequence, clip_len, weight)
SOURCES = {
    "video_long": (True, 2, 40, 40, 3.0),
    "video_short": (True, 4, 13, 7, 1.0),
    "video_cut": (True, 3, 12, 6, 2.0),
    "image_a": (False, 1, 30, 1, 2.0),
    "image_b": (False, 2, 10, 1, 1.0),
}


class TinyReader(Reader):
    """A procedural dataset: ``sequences`` sequences of ``frames`` slanted-plane frames."""

    layout = "(procedural)"

    def __init__(self, name: str, video: bool, sequences: int, frames: int) -> None:
        super().__init__(".", "train")
        self.name, self.video, self.n_seq, self.n_frames = name, video, sequences, frames

    def check_layout(self) -> None:
        return None

    def sequences(self) -> list[SequenceRef]:
        return [SequenceRef(name=f"s{i}", frame_ids=list(range(self.n_frames)), video=self.video)
                for i in range(self.n_seq)]

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        rng = np.random.default_rng(int(frame_id) + 1000 * int(seq.name[1:]))
        v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        depth = (2.0 + 0.01 * u + 0.02 * v + rng.random()).astype(np.float32)
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        return RawFrame(rgb=rgb, depth=depth, mask=np.ones((H, W), bool), K=np.array([20.0, 20.0, W / 2, H / 2]),
                        frame_id=frame_id)


def build_sources(root: Path) -> None:
    for name, (video, n_seq, n_frames, clip_len, _) in SOURCES.items():
        build(TinyReader(name, video, n_seq, n_frames), root,
              BuildOptions(clip_len=clip_len, height=H, width=W, shard_frames=10, progress=False))


def realised(root: Path, mode: str, frames: int, seed: int) -> dict[str, float]:
    """Share of drawn frames per dataset (dataset = the first part of each batch key)."""
    weights = {k: v[-1] for k, v in SOURCES.items()}
    dm = ShardDataModule(str(root), weights, mode=mode, num_frames=(2, 6) if mode == "clip" else (1, 1),
                         batch_size=8, num_workers=0, frames_per_clip=4, shuffle_buffer=16, seed=seed,
                         epoch_batches=10**6, pin_memory=False)
    counts: Counter = Counter()
    for batch in dm.train_stream():
        T = batch["rgb"].shape[1]
        for key in batch["key"]:
            counts[key.split("/", 1)[0]] += T
        if sum(counts.values()) >= frames:
            break
    total = sum(counts.values())
    return {k: counts[k] / total for k in weights if mode == "image" or SOURCES[k][0]}


def run(frames: int, seed: int) -> dict:
    """The shares table and its headline figures; the package's logging is quiet meanwhile, then restored."""
    log = logging.getLogger("gcrafter")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        return _shares(frames, seed)
    finally:
        log.setLevel(level)


def _shares(frames: int, seed: int) -> dict:
    worst = 0.0
    print(f"{'mode':<6} {'dataset':<12} {'weight share':>13} {'realised':>9} {'rel error':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        build_sources(root)
        for mode in ("image", "clip"):
            shares = realised(root, mode, frames, seed)
            total = sum(SOURCES[k][-1] for k in shares)
            for name, got in shares.items():
                want = SOURCES[name][-1] / total
                err = abs(got - want) / want
                worst = max(worst, err)
                print(f"{mode:<6} {name:<12} {want:>13.3f} {got:>9.3f} {err:>10.3f}")
    return {"max_share_rel_error": round(worst, 4), "frames_per_mode": frames}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=12000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    result = run(args.frames, args.seed)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
