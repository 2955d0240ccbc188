"""Training-loader throughput vs the raw decode bound.

    python benchmarks/data_throughput.py [--shards ROOT] [--batches 12] [--batch-size 8] [--frames 8]

Frames/s of ``ShardDataModule``'s training loader (image mode and clip mode, 1 and 2 workers) next to the
raw decode bound: decoding the same frames (every frame of the shard set; JPEG + 16-bit PNG with OpenCV,
bytes already in memory, no pipeline) with the same number of processes. A second table compares CPU time
in one process (the loader with ``num_workers=0`` vs plain decoding): the per-worker efficiency, robust to a
shared machine; its ``+zoom`` rows add the paper's random-resize augmentation. The wall-clock rows with
workers also pay for handing batches to the main process (torch's shared-memory hand-over), which the
bound does not; the line after the tables gives that hand-over's own cost per frame (``share_memory_`` of
a batch's tensors, one process). The loader hands over depth as its uint16 codes; the float32 depth, its
mask-aware resample and the clip scale are made on the training device after the transfer
(:func:`gcrafter.data.decode.finish_depth`), which this benchmark times separately on the CPU. The
headline ``loader_vs_decode`` is the worst wall-clock row's ratio.

Two shard sets are measured: ``clean``, the procedural synthetic set (smooth images, ~90 KB a frame), and
``textured``, the same scenes with sensor-like noise (RGB sigma 4, depth 0.2 %), whose ~320 KB frames are
closer to the real datasets' (decoding costs more per frame there, the loader's own work does not).
Without ``--shards`` both sets are built at 320x640 in a temporary folder. Prints a table; the last line
is one JSON object.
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

from data_prep.build import BuildOptions, build
from data_prep.readers.base import RawFrame
from data_prep.synthetic import SyntheticReader, ensure_synthetic_shards
from gcrafter.data.codec import member
from gcrafter.data.datamodule import ShardDataModule
from gcrafter.data.decode import finish_depth
from gcrafter.data.shards import list_shards
from gcrafter.data.tario import member_bytes, tar_samples

PAPER_ZOOM = (1.0, 1.5)  # conf/data/mix.yaml random_resize
MIN_LOADER_VS_DECODE = 0.6  # the headline: the worst wall-clock row's loader / decode ratio


class TexturedReader(SyntheticReader):
    """The synthetic scenes with sensor-like noise: frame sizes like real data."""

    def load_frame(self, seq, frame_id) -> RawFrame:
        f = super().load_frame(seq, frame_id)
        rng = np.random.default_rng([int(frame_id), seq.extra["index"]])
        rgb = np.clip(f.rgb + rng.normal(0.0, 4.0, f.rgb.shape), 0, 255).astype(np.uint8)
        depth = (f.depth * (1.0 + rng.normal(0.0, 2e-3, f.depth.shape))).astype(np.float32)
        return RawFrame(rgb=rgb, depth=depth, mask=f.mask, K=f.K, frame_id=frame_id)


def make_sets(tmp: str, shards: Path | None) -> dict[str, str]:
    """``{"clean": root, "textured": root}`` (``--shards`` replaces both by one given root)."""
    if shards is not None:
        return {"given": str(shards)}
    roots = {"clean": f"{tmp}/clean", "textured": f"{tmp}/textured"}
    ensure_synthetic_shards(roots["clean"], sequences=8, frames=24, val_sequences=0)
    build(TexturedReader(sequences=8, frames=24), roots["textured"], BuildOptions(shard_frames=24, progress=False))
    return roots


def frame_bytes(urls: list[str], limit: int) -> list[tuple[bytes, bytes]]:
    """``(jpeg, png)`` bytes of up to ``limit`` frames from the shards."""
    out: list[tuple[bytes, bytes]] = []
    for sample in tar_samples([{"url": u} for u in urls], lambda exn: False):
        i = 0
        while member(i, "rgb.jpg") in sample and len(out) < limit:
            out.append((member_bytes(sample[member(i, "rgb.jpg")]), member_bytes(sample[member(i, "depth.png")])))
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


def _timed_decode(frames: list[tuple[bytes, bytes]]) -> tuple[int, float, float]:
    t, c = time.perf_counter(), time.process_time()
    n = _decode_all(frames)
    return n, time.perf_counter() - t, time.process_time() - c


def decode_bound(frames: list[tuple[bytes, bytes]], procs: int, pool=None) -> tuple[float, float]:
    """``(wall frames/s, frames per CPU-second)`` of plain decoding with ``procs`` processes."""
    if procs == 1:
        n, wall, cpu = _timed_decode(frames)
        return n / wall, n / cpu
    t = time.perf_counter()
    parts = pool.map(_timed_decode, [frames[i::procs] for i in range(procs)])
    wall = time.perf_counter() - t
    n = sum(p[0] for p in parts)
    return n / wall, n / sum(p[2] for p in parts)


def handover_ms_per_frame(batch_size: int, height: int = 320, width: int = 640, repeats: int = 20) -> float:
    """Median ms per frame of moving one image-mode batch's tensors (``rgb``, ``K``, the depth codes and their
    factors, as the loader makes them) into shared memory, which torch does for every batch a worker hands
    over."""
    times = []
    for _ in range(repeats):
        batch = [torch.ones(batch_size, 1, height, width, 3, dtype=torch.uint8), torch.ones(batch_size, 1, 4),
                 torch.ones(batch_size, 2, 256)]
        batch += [torch.ones(1, height, width, dtype=torch.int16) for _ in range(batch_size)]
        t = time.perf_counter()
        for tensor in batch:
            tensor.share_memory_()
        times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1e3 / batch_size


def finish_ms_per_frame(root: str, batch_size: int, zoom: tuple[float, float], repeats: int = 5) -> float:
    """Median ms per frame of :func:`finish_depth` (codes -> resampled, normalised float32 depth and mask) on
    this CPU, one thread: the depth work the training device does after the transfer."""
    it = iter(make_module(root, "image", 0, repeats, batch_size, 1, zoom).train_dataloader())
    times = []
    for _ in range(repeats):
        batch = next(it)
        t = time.perf_counter()
        finish_depth(batch)
        times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1e3 / batch_size


WARMUP = 6  # batches per worker before timing: the allocator's heap reaches its steady size


def make_module(root: str, mode: str, workers: int, batches: int, batch_size: int, frames: int,
                zoom: tuple[float, float] = (1.0, 1.0)) -> ShardDataModule:
    num_frames = (1, 1) if mode == "image" else (frames, frames)
    return ShardDataModule(root=root, datasets={"synthetic": 1.0}, mode=mode, num_frames=num_frames,
                           batch_size=batch_size, num_workers=workers,
                           epoch_batches=batches + WARMUP * max(workers, 1), shuffle_buffer=8, pin_memory=False,
                           persistent_workers=False, random_resize=zoom)


def loader_fps(root: str, mode: str, workers: int, batches: int, batch_size: int, frames: int,
               zoom: tuple[float, float] = (1.0, 1.0)) -> tuple[float, float]:
    """``(wall frames/s, frames per CPU-second of this process)`` after a warm-up of ``WARMUP`` batches per
    worker. The CPU figure is meaningful with ``workers=0`` (all work in this process): the per-worker cost.
    ``zoom``: the random-resize augmentation's range (``(1, 1)`` = off).
    """
    it = iter(make_module(root, mode, workers, batches, batch_size, frames, zoom).train_dataloader())
    for _ in range(WARMUP * max(workers, 1)):
        next(it)
    n, t, c = 0, time.perf_counter(), time.process_time()
    for _ in range(batches):
        b = next(it)
        n += b["rgb"].shape[0] * b["rgb"].shape[1]
    return n / (time.perf_counter() - t), n / (time.process_time() - c)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shards", type=Path, default=None,
                   help="shard root holding synthetic/ (default: build the clean and textured sets)")
    p.add_argument("--batches", type=int, default=12)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--frames", type=int, default=8, help="T of the clip-mode rows")
    p.add_argument("--repeats", type=int, default=3, help="interleaved repetitions; the best of each is kept")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    figures: dict = {}
    rows, cpu_rows = [], []
    with tempfile.TemporaryDirectory() as tmp, mp.get_context("spawn").Pool(2) as pool:
        for name, root in make_sets(tmp, args.shards).items():
            frames = frame_bytes(list_shards(root, "synthetic"), 10**6)  # every frame the loader draws from
            pool.map(_decode_all, [frames[:4], frames[4:8]])  # warm the pool
            best: dict = {}

            def keep(key, value, best=best):
                best[key] = tuple(max(a, b) for a, b in zip(best.get(key, (0.0, 0.0)), value))

            for _ in range(args.repeats):  # interleaved, best of N: the machine may be shared
                keep(("decode", 1), decode_bound(frames, 1))
                keep(("decode", 2), decode_bound(frames, 2, pool))
                for mode in ("image", "clip"):
                    for w in (0, 1, 2):
                        keep((mode, w), loader_fps(root, mode, w, args.batches, args.batch_size, args.frames))
                    keep((mode, "zoom"), loader_fps(root, mode, 0, args.batches, args.batch_size, args.frames,
                                                    PAPER_ZOOM))
            kb = sum(len(a) + len(b) for a, b in frames) / len(frames) / 1e3
            for mode in ("image", "clip"):
                for w in (1, 2):
                    fps, ref = best[(mode, w)][0], best[("decode", w)][0]
                    rows.append((name, mode, w, fps, ref))
                    figures[f"{name}_{mode}_{w}w_vs_decode"] = round(fps / ref, 3)
                ref = best[("decode", 1)][1]
                for label, key, tag in ((mode, (mode, 0), ""), (f"{mode}+zoom", (mode, "zoom"), "_zoom")):
                    cpu = best[key][1]
                    cpu_rows.append((name, kb, label, cpu, ref))
                    figures[f"{name}_{mode}{tag}_per_worker_cpu_vs_decode"] = round(cpu / ref, 3)
            figures[f"{name}_decode_fps_1"] = round(best[("decode", 1)][0], 1)
            for tag, zoom in (("", (1.0, 1.0)), ("_zoom", PAPER_ZOOM)):
                figures[f"{name}_finish{tag}_cpu_ms_per_frame"] = round(finish_ms_per_frame(root, args.batch_size, zoom), 3)
    print(f"{'set':<9} {'mode':<6} {'workers':>7} {'loader fr/s':>12} {'decode fr/s':>12} {'ratio':>6}   (wall clock)")
    for name, mode, w, fps, ref in rows:
        print(f"{name:<9} {mode:<6} {w:>7} {fps:>12.1f} {ref:>12.1f} {fps / ref:>6.2f}")
    print(f"{'set':<9} {'KB/frame':>8} {'mode':<10} {'loader fr/cpu-s':>16} {'decode fr/cpu-s':>16} {'ratio':>6}"
          "   (one process, CPU time: per-worker efficiency)")
    for name, kb, mode, cpu, ref in cpu_rows:
        print(f"{name:<9} {kb:>8.0f} {mode:<10} {cpu:>16.1f} {ref:>16.1f} {cpu / ref:>6.2f}")
    print(f"(+zoom: with the paper's random-resize augmentation, random_resize={list(PAPER_ZOOM)} as in "
          "conf/data/mix.yaml: a bilinear resample of every RGB frame that the decode bound does not do)")
    handover = handover_ms_per_frame(args.batch_size)
    figures["handover_ms_per_frame"] = round(handover, 3)
    decode_ms = {k[: -len("_decode_fps_1")]: 1e3 / v for k, v in figures.items() if k.endswith("_decode_fps_1")}
    shares = ", ".join(f"{handover / ms:.2f}x a {name} decode" for name, ms in decode_ms.items())
    print(f"hand-over to the main process (torch moves each batch into shared memory; 320x640 image batches, "
          f"one process): {handover:.2f} ms a frame ({shares}); the workers pay it, the decode bound does not")
    finish = ", ".join(f"{k[: -len('_cpu_ms_per_frame')]} {v:.2f} ms" for k, v in figures.items() if "_finish" in k)
    print(f"depth from the codes on the training device (finish_depth; here on this CPU, one thread, a frame): {finish}")
    worst = min(rows, key=lambda r: r[3] / r[4])
    print(f"worst wall-clock row: {worst[0]} {worst[1]} {worst[2]} workers, loader / decode = "
          f"{worst[3] / worst[4]:.2f} (must stay >= {MIN_LOADER_VS_DECODE})")
    print(json.dumps({"loader_vs_decode": round(worst[3] / worst[4], 3), **figures}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
