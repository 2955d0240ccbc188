"""Inference cost per stage (the paper's limitations table): seconds per frame and peak memory; with
``--compare``, our pipeline side by side with the released pipeline's restatement.

    python benchmarks/inference.py [--device cpu] [--size tiny] [--height 64 --width 128] [--frames 16]
                                   [--variant determ] [--window 110 --overlap 25] [--decode-chunk-size 8]
    python benchmarks/inference.py --device cuda --size full --height 576 --width 1024 --frames 110 --variant diff
    python benchmarks/inference.py --compare [--variants determ,diff] [--repeats 5] [--lean] [--compile] ...

``--compare`` (see :mod:`inference_compare`) runs ours and ``tests/released_reference.py`` on the same components,
frames, prior and settings, interleaved, and ends with ``ratio_vs_released`` (ours / released median wall time,
``determ``) and ``ratio_vs_released_diff``.

Stages: ``prior`` (the per-frame prior and its post-processing; here the weight-free ``flat`` prior, so MoGe's own
cost is not included), ``encode`` (CLIP embeddings, SVD video latents, prior latents), ``unet`` (one pass for
``determ``, ``--steps`` Euler steps for ``diff``, all windows) and ``decode`` (point-map VAE and recovery).
``--size tiny`` uses the tiny random components of ``gcrafter.pipeline.tiny`` (runs on a CPU in seconds);
``--size full`` builds the released architectures (SVD-xt UNet, SVD VAE, CLIP ViT-H/14, point-map VAE) with
random weights, so the numbers are the real network costs without downloading anything. Peak memory is
``torch.cuda.max_memory_allocated`` within each stage on CUDA and the growth of the process's peak RSS on the CPU.
A warm-up run on a short clip comes first. Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from full_size import full_components

from gcrafter.cli.infer import DTYPES
from gcrafter.models.priors import get_prior
from gcrafter.pipeline import GeometryCrafterPipeline, InferenceOptions, TensorSource
from gcrafter.pipeline.components import load_components
from gcrafter.pipeline.profiling import STAGES
from gcrafter.pipeline.tiny import write_tiny_components


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--size", choices=("tiny", "full"), default="tiny")
    ap.add_argument("--dtype", choices=("fp32", "fp16", "bf16"), default=None, help="UNet/CLIP (default fp16 on CUDA)")
    ap.add_argument("--variant", choices=("determ", "diff"), default="determ")
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--window", type=int, default=110)
    ap.add_argument("--overlap", type=int, default=25)
    ap.add_argument("--decode-chunk-size", type=int, default=8)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--low-memory", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--compare", action="store_true", help="ours vs the released restatement, interleaved")
    ap.add_argument("--variants", default="determ,diff", help="--compare: variants to run")
    ap.add_argument("--repeats", type=int, default=5, help="--compare: timed runs of each pipeline")
    ap.add_argument("--lean", action="store_true", help="--compare: also ours in the memory-lean mode")
    ap.add_argument("--compile", action="store_true", help="--compare: also ours with torch.compile")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.compare:
        from inference_compare import compare

        compare(args)
        return
    device = torch.device(args.device)
    dtype = DTYPES.get(args.dtype, torch.float16 if device.type == "cuda" else torch.float32)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        if args.size == "tiny":
            comps = load_components(*write_tiny_components(Path(tmp)), variant=args.variant)
        else:
            comps = full_components(args.variant, device)
        pipe = GeometryCrafterPipeline(comps, device, dtype)
    build_s = time.perf_counter() - t0
    prior = get_prior("flat")
    opts = InferenceOptions(height=args.height, width=args.width, window_size=args.window, overlap=args.overlap,
                            decode_chunk_size=args.decode_chunk_size, num_inference_steps=args.steps,
                            low_memory=args.low_memory, progress=False)
    g = torch.Generator().manual_seed(0)
    warm = torch.rand(min(4, args.frames), 3, args.height, args.width, generator=g)
    pipe.infer(TensorSource(warm), prior, opts, torch.Generator(device).manual_seed(0))
    frames = torch.rand(args.frames, 3, args.height, args.width, generator=g)
    if device.type == "cuda":
        torch.cuda.empty_cache()
    t1 = time.perf_counter()
    pipe.infer(TensorSource(frames), prior, opts, torch.Generator(device).manual_seed(0))
    total = time.perf_counter() - t1
    summary = pipe.timer.summary()

    T = args.frames
    print(f"GeometryCrafter inference ({args.variant}, {args.size} components, {device}, {dtype}, {T} frames "
          f"{args.height}x{args.width}, window {args.window}/{args.overlap}, decode chunk {args.decode_chunk_size})")
    print(f"{'stage':<8} {'s/frame':>10} {'total s':>9} {'peak MiB':>10}")
    for st in STAGES:
        s = summary.get(st, {"seconds": 0.0, "peak_mib": 0.0})
        print(f"{st:<8} {s['seconds'] / T:>10.4f} {s['seconds']:>9.2f} {s['peak_mib']:>10.1f}")
    print(f"{'total':<8} {total / T:>10.4f} {total:>9.2f}   ({T / total:.2f} frames/s; build {build_s:.1f} s)")
    peak_all = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None
    print(json.dumps({
        "device": str(device), "size": args.size, "variant": args.variant, "dtype": str(dtype).replace("torch.", ""),
        "frames": T, "height": args.height, "width": args.width,
        "s_per_frame": {st: round(summary.get(st, {"seconds": 0.0})["seconds"] / T, 5) for st in STAGES},
        "peak_mib": {st: summary.get(st, {"peak_mib": 0.0})["peak_mib"] for st in STAGES},
        "total_s_per_frame": round(total / T, 5), "fps": round(T / total, 3),
        "peak_mib_overall": round(peak_all, 1) if peak_all is not None else None,
    }))


if __name__ == "__main__":
    main()
