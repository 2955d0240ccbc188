"""Throughput of ``gcrafter-evaluate``'s per-clip scoring (both protocols) on synthetic clips.

Prints a table (frames per second and megapixels per second for a dense and a LiDAR-sparse clip at the
KITTI crop size) and, as its last line, one JSON object with the headline figures.

    python benchmarks/eval_throughput.py [--frames 8] [--height 368] [--width 736] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from gcrafter.eval.gt import GTClip
from gcrafter.eval.predictions import Prediction
from gcrafter.eval.protocol import ProtocolConfig, evaluate_clip


def clip(frames: int, h: int, w: int, density: float, g: torch.Generator) -> tuple[Prediction, GTClip]:
    gt = torch.rand(frames, h, w, 3, generator=g) + torch.tensor([0.0, 0.0, 2.0])  # [T, H, W, 3]
    pred = gt * (1 + 0.1 * torch.rand(frames, h, w, 1, generator=g))
    valid = torch.rand(frames, h, w, generator=g) < density  # [T, H, W]
    return Prediction("point_map", pred), GTClip(gt, valid)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--height", type=int, default=368)
    p.add_argument("--width", type=int, default=736)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    g = torch.Generator().manual_seed(0)
    cfg = ProtocolConfig.for_dataset("kitti")
    rows, headline = [], {}
    for name, density in (("dense", 1.0), ("sparse_10pct", 0.1)):
        pred, gt = clip(args.frames, args.height, args.width, density, g)
        evaluate_clip(pred, gt, cfg, args.device)  # warm-up
        t0 = time.perf_counter()
        evaluate_clip(pred, gt, cfg, args.device)
        dt = time.perf_counter() - t0
        fps = args.frames / dt
        mpx = args.frames * args.height * args.width / dt / 1e6
        rows.append((name, args.frames, f"{args.height}x{args.width}", f"{dt:.2f}", f"{fps:.1f}", f"{mpx:.2f}"))
        headline[f"{name}_frames_per_s"] = round(fps, 2)
    print(f"{'clip':<14}{'T':>4}{'size':>10}{'seconds':>10}{'frames/s':>10}{'Mpx/s':>8}")
    for r in rows:
        print(f"{r[0]:<14}{r[1]:>4}{r[2]:>10}{r[3]:>10}{r[4]:>10}{r[5]:>8}")
    print(json.dumps(headline | {"device": args.device, "threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
