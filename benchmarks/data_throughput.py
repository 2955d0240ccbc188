"""Training-loader throughput vs the raw decode bound.

    python benchmarks/data_throughput.py [--shards ROOT] [--batches 12] [--batch-size 8] [--frames 8]

Frames/s of ``ShardDataModule``'s training loader (image mode and clip mode, 1 and 2 workers) next to the
raw decode bound: decoding the same kind of frames (JPEG + 16-bit PNG with OpenCV, bytes already in
memory, no pipeline) with the same number of processes. Without ``--shards`` a synthetic shard set at
320x640 is built in a temporary folder. Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from gcrafter.data.codec import member
from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.shards import ensure_synthetic_shards, list_shards
from gcrafter.data.tario import iter_tar_members


def frame_bytes(urls: list[str], limit: int) -> list[tuple[bytes, bytes]]:
    """``(jpeg, png)`` bytes of up to ``limit`` frames from the shards."""
    out: list[tuple[bytes, bytes]] = []
    for url in urls:
        with open(url, "rb") as f:
            members = dict(iter_tar_members(f))
        keys = sorted({name.rsplit(".", 3)[0] for name in members if name.endswith(".meta.json")})
        for key in keys:
            i = 0
            while f"{key}.{member(i, 'rgb.jpg')}" in members and len(out) < limit:
                out.append((members[f"{key}.{member(i, 'rgb.jpg')}"], members[f"{key}.{member(i, 'depth.png')}"]))
                i += 1
        if len(out) >= limit:
            break
    return out


def _decode_all(frames: list[tuple[bytes, bytes]]) -> int:
    cv2.setNumThreads(1)
    for jpg, png in frames:
        cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR_RGB)
        cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    return len(frames)


def decode_bound(frames: list[tuple[bytes, bytes]], procs: int, repeats: int = 3) -> float:
    """Frames/s of plain decoding with ``procs`` processes (best of ``repeats``)."""
    best = 0.0
    if procs == 1:
        _decode_all(frames[:8])
        for _ in range(repeats):
            t = time.perf_counter()
            n = _decode_all(frames)
            best = max(best, n / (time.perf_counter() - t))
        return best
    chunks = [frames[i::procs] for i in range(procs)]
    with mp.get_context("spawn").Pool(procs) as pool:
        pool.map(_decode_all, [c[:4] for c in chunks])
        for _ in range(repeats):
            t = time.perf_counter()
            n = sum(pool.map(_decode_all, chunks))
            best = max(best, n / (time.perf_counter() - t))
    return best


def loader_fps(root: str, mode: str, workers: int, batches: int, batch_size: int, frames: int) -> float:
    """Frames/s of the training loader after a warm-up of 2 batches per worker."""
    num_frames = (1, 1) if mode == "image" else (frames, frames)
    dm = ShardDataModule(root=root, datasets={"synthetic": 1.0}, mode=mode, num_frames=num_frames,
                         batch_size=batch_size, num_workers=workers, epoch_batches=batches + 2 * max(workers, 1),
                         shuffle_buffer=8, pin_memory=False, persistent_workers=False)
    it = iter(dm.train_dataloader())
    for _ in range(2 * max(workers, 1)):
        next(it)
    n, t = 0, time.perf_counter()
    for _ in range(batches):
        b = next(it)
        n += b["depth"].shape[0] * b["depth"].shape[1]
    return n / (time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shards", type=Path, default=None, help="shard root holding synthetic/ (default: build one)")
    p.add_argument("--batches", type=int, default=12)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--frames", type=int, default=8, help="T of the clip-mode rows")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = str(args.shards or tmp)
        if args.shards is None:
            ensure_synthetic_shards(root, sequences=8, frames=24, val_sequences=0)
        frames = frame_bytes(list_shards(root, "synthetic"), 192)
        bound = {w: decode_bound(frames, w) for w in (1, 2)}
        rows, figures = [], {}
        for mode in ("image", "clip"):
            for w in (1, 2):
                fps = loader_fps(root, mode, w, args.batches, args.batch_size, args.frames)
                ratio = fps / bound[w]
                rows.append((mode, w, fps, bound[w], ratio))
                figures[f"{mode}_{w}w_vs_decode"] = round(ratio, 3)
    print(f"{'mode':<6} {'workers':>7} {'loader fr/s':>12} {'decode fr/s':>12} {'ratio':>6}")
    for mode, w, fps, b, r in rows:
        print(f"{mode:<6} {w:>7} {fps:>12.1f} {b:>12.1f} {r:>6.2f}")
    figures.update({"decode_fps_1": round(bound[1], 1), "decode_fps_2": round(bound[2], 1)})
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
