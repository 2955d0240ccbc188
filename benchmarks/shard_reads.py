"""Reading 150-frame shard samples: through the member index (lazy members) vs webdataset's whole-sample reader.

    python benchmarks/shard_reads.py [--samples 4] [--frames 150] [--repeats 3]

Builds one shard of ``--samples`` clips of ``--frames`` frames with real-sized members (a noisy 320x640
JPEG at quality 95 and its 16-bit depth PNG, the same bytes for every frame) and measures, per sample:
the time to turn the shard into samples (``tar_samples`` with the index; webdataset's ``tarfile_samples``,
which reads every member), the bytes a sample holds while it waits in a shuffle buffer, and the time to
read (and, for the index, CRC-check) the members of a window of 4 frames (image mode) and of 25 frames (a
clip-mode window) next to decoding them. Timings are the best of ``--repeats`` interleaved runs. Prints a
table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import webdataset as wds
from webdataset.tariterators import tarfile_samples

from data_prep.shards.writer import AtomicShardWriter
from gcrafter.data.codec import decode_depth_png, decode_rgb_jpeg, encode_depth_png, encode_rgb_jpeg, member
from gcrafter.data.tario import member_bytes, tar_samples

WINDOWS = (4, 25)  # frames a sample's visit decodes: image mode (frames_per_clip) and a clip-mode window


def make_shard(folder: Path, samples: int, frames: int) -> tuple[str, bytes, bytes]:
    """One indexed shard; returns its path and the frame's JPEG and PNG bytes."""
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:320, 0:640]
    rgb = np.clip(np.stack([u % 256, v % 256, (u + v) % 256], -1) + rng.normal(0, 4, (320, 640, 3)), 0, 255)
    jpg = encode_rgb_jpeg(rgb.astype(np.uint8))
    png = encode_depth_png((1000 + 60 * u + 30 * v + rng.integers(0, 50, (320, 640))).astype(np.uint16))
    meta = json.dumps({"frame_ids": list(range(frames)), "K": [[500.0, 500.0, 319.5, 159.5]] * frames}).encode()
    path = folder / "train-000000.tar"
    with AtomicShardWriter(path) as writer:
        for s in range(samples):
            sample = {"__key__": f"seq/{s * frames:06d}", "meta.json": meta}
            for i in range(frames):
                sample[member(i, "rgb.jpg")], sample[member(i, "depth.png")] = jpg, png
            writer.write(sample, frames)
    return str(path), jpg, png


def _held(sample: dict) -> int:
    return sum(len(v) for k, v in sample.items() if isinstance(v, bytes) and not k.startswith("__"))


def visit(url: str, indexed: bool) -> tuple[float, float, dict[int, float]]:
    """``(ms per sample to make the samples, bytes held per sample, {window: ms to read its members})``."""
    t = time.perf_counter()
    if indexed:
        samples = list(tar_samples([{"url": url}], wds.reraise_exception))
    else:
        samples = list(tarfile_samples([{"url": url}]))
    make = (time.perf_counter() - t) / len(samples)
    reads = {}
    for n in WINDOWS:
        t = time.perf_counter()
        for s in samples:
            for i in range(n):
                member_bytes(s[member(i, "rgb.jpg")]), member_bytes(s[member(i, "depth.png")])
        reads[n] = 1e3 * (time.perf_counter() - t) / len(samples)
    return 1e3 * make, sum(map(_held, samples)) / len(samples), reads


def decode_ms(jpg: bytes, png: bytes, repeats: int = 20) -> float:
    """ms to decode one frame (JPEG + depth PNG), best of ``repeats``."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        decode_rgb_jpeg(jpg), decode_depth_png(png)
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=4)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        url, jpg, png = make_shard(Path(tmp), args.samples, args.frames)
        best: dict = {}
        for _ in range(args.repeats):
            for name, indexed in (("index", True), ("webdataset", False)):
                make, held, reads = visit(url, indexed)
                old = best.get(name)
                best[name] = (make, held, reads) if old is None else (
                    min(old[0], make), held, {n: min(old[2][n], reads[n]) for n in WINDOWS})
        frame = decode_ms(jpg, png)
    kb = (len(jpg) + len(png)) / 1e3
    print(f"{args.samples} samples of {args.frames} frames, {kb:.0f} KB a frame; decoding a frame: {frame:.2f} ms")
    print(f"{'reader':<11} {'ms/sample':>10} {'MB held/sample':>15} " +
          " ".join(f"{f'read {n} fr ms':>13} {f'vs decode {n}':>12}" for n in WINDOWS))
    figures = {"frame_decode_ms": round(frame, 3), "frame_kb": round(kb, 1)}
    for name, (make, held, reads) in best.items():
        cols = " ".join(f"{reads[n]:>13.2f} {(make + reads[n]) / (n * frame):>12.2f}" for n in WINDOWS)
        print(f"{name:<11} {make:>10.2f} {held / 1e6:>15.3f} {cols}")
        figures[f"{name}_ms_per_sample"] = round(make, 3)
        figures[f"{name}_mb_held_per_sample"] = round(held / 1e6, 4)
        for n in WINDOWS:
            figures[f"{name}_visit_vs_decode_{n}"] = round((make + reads[n]) / (n * frame), 3)
    print("(vs decode N: making the sample plus reading N frames' members, over decoding those N frames)")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
