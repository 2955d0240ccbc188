"""Peak memory and step time of UNet stage 2 (temporal layers trained) against clip length, with and without
gradient checkpointing, on a small UNet config.

    python benchmarks/unet_memory.py [--frames 25 55 110] [--latent 16 32] [--device auto|cpu|cuda]

One training step = EDM denoiser forward over ``[noisy, video, prior]`` latents (12 channels), MSE, backward
into the temporal parameters only (stage 2), AdamW step.

Memory measure:
- CUDA: ``torch.cuda.max_memory_allocated`` during a step, minus the allocation before it (activations,
  gradients and optimiser state of the step; weights excluded).
- CPU: each configuration runs in a fresh subprocess; the figure is the process's peak resident set size
  (``resource.getrusage(RUSAGE_SELF).ru_maxrss``) after two steps minus the resident size just before them
  (``/proc/self/statm``). Large CPU tensors are ``mmap``-backed and returned to the OS when freed, so this is the
  physical peak of the step's activations, gradients and optimiser state. (tracemalloc cannot see tensor memory.)
Step time: the median of the timed steps after one warm-up step.

The last line is one JSON object: peaks at the longest clip with/without checkpointing, the saving, the
linearity of the peak in T (R^2 of a line fit and the ratio of the per-frame slopes 25->55 vs 55->110).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import torch

from gcrafter.models.edm import EDMDenoiser
from gcrafter.models.tiny import unet_config
from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid, temporal_parameters


def build(device: str, checkpointing: bool) -> tuple[EDMDenoiser, torch.optim.Optimizer]:
    torch.manual_seed(0)
    unet = UNetSpatioTemporalConditionModelVid2vid(**unet_config(12)).to(device)
    unet.requires_grad_(False)
    params = [p for _, p in temporal_parameters(unet)]
    for p in params:
        p.requires_grad_(True)
    if checkpointing:
        unet.enable_gradient_checkpointing()
    unet.train()
    return EDMDenoiser(unet), torch.optim.AdamW(params, lr=1e-5)


def step(den: EDMDenoiser, opt: torch.optim.Optimizer, T: int, h: int, w: int, device: str) -> None:
    g = torch.Generator(device=device).manual_seed(T)
    z = torch.randn(1, T, 4, h, w, device=device, generator=g)  # [1, T, 4, h, w] target latent
    cond = torch.randn(1, T, 8, h, w, device=device, generator=g)  # video + prior latents
    emb = torch.randn(1, T, 32, device=device, generator=g)  # per-frame CLIP embeddings
    ids = torch.tensor([[7.0, 127.0, 0.02]], device=device)
    sigma = torch.full((1,), 1.5, device=device)
    noise = torch.randn(z.shape, device=device, generator=g)
    out = den(z + sigma * noise, sigma, cond, emb, ids)
    loss = (out - z).square().mean()
    loss.backward()
    opt.step()
    opt.zero_grad(set_to_none=True)


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def measure(T: int, checkpointing: bool, h: int, w: int, device: str, repeats: int) -> dict:
    """Run in this process: ``{"peak_mb", "step_s"}``."""
    den, opt = build(device, checkpointing)
    times = []
    if device == "cuda":
        step(den, opt, T, h, w, device)  # warm-up (kernels, optimiser state)
        torch.cuda.synchronize()
        base = torch.cuda.memory_allocated()
        torch.cuda.reset_peak_memory_stats()
        for _ in range(repeats):
            t0 = time.perf_counter()
            step(den, opt, T, h, w, device)
            torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
        peak = torch.cuda.max_memory_allocated() - base
    else:
        base = _rss_bytes()
        for i in range(repeats + 1):
            t0 = time.perf_counter()
            step(den, opt, T, h, w, device)
            if i:
                times.append(time.perf_counter() - t0)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - base  # ru_maxrss is KiB on Linux
    return {"peak_mb": peak / 2**20, "step_s": statistics.median(times)}


def run_config(T: int, checkpointing: bool, args) -> dict:
    if args.device == "cuda":
        return measure(T, checkpointing, *args.latent, "cuda", args.repeats)
    cmd = [sys.executable, __file__, "--child", str(T), str(int(checkpointing)), "--latent", *map(str, args.latent),
           "--repeats", str(args.repeats), "--threads", str(args.threads)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _rounded(v: float | None) -> float | None:
    return None if v is None else round(v, 4)


def line_fit_r2(xs: list[float], ys: list[float]) -> float | None:
    """R^2 of the least-squares line through ``(xs, ys)``; None for fewer than two distinct ``xs``."""
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return None
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx
    a = my - b * mx
    ss_res = sum((y - a - b * x) ** 2 for x, y in zip(xs, ys))
    ss_tot = sum((y - my) ** 2 for y in ys)
    return 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, nargs="+", default=[25, 55, 110], help="clip lengths T")
    p.add_argument("--latent", type=int, nargs=2, default=[16, 32], metavar=("H", "W"), help="latent size")
    p.add_argument("--repeats", type=int, default=1, help="timed steps per configuration (after a warm-up)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--threads", type=int, default=1, help="CPU threads per run (default 1)")
    p.add_argument("--child", nargs=2, type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.child:
        print(json.dumps(measure(args.child[0], bool(args.child[1]), *args.latent, "cpu", args.repeats)))
        return
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    rows = []
    for ckpt in (False, True):
        for T in args.frames:
            r = run_config(T, ckpt, args)
            rows.append({"T": T, "checkpointing": ckpt, **r})
    h, w = args.latent
    print(f"UNet stage 2 step (tiny UNet 32/64 channels, latent {h}x{w}, batch 1, temporal layers trained), "
          f"device {args.device}, memory = {'CUDA max allocated' if args.device == 'cuda' else 'peak RSS delta'}")
    print(f"{'T':>5} {'checkpointing':>14} {'peak MB':>10} {'MB/frame':>9} {'step s':>8}")
    for r in rows:
        print(f"{r['T']:>5} {str(r['checkpointing']):>14} {r['peak_mb']:>10.1f} {r['peak_mb'] / r['T']:>9.2f} "
              f"{r['step_s']:>8.2f}")
    plain = [r for r in rows if not r["checkpointing"]]
    ckpt = [r for r in rows if r["checkpointing"]]
    Tmax = max(args.frames)
    p_plain = next(r for r in plain if r["T"] == Tmax)
    p_ckpt = next(r for r in ckpt if r["T"] == Tmax)
    summary = {
        "device": args.device,
        "latent": [h, w],
        f"peak_mb_T{Tmax}": round(p_plain["peak_mb"], 1),
        f"peak_mb_T{Tmax}_ckpt": round(p_ckpt["peak_mb"], 1),
        "ckpt_memory_ratio": round(p_ckpt["peak_mb"] / p_plain["peak_mb"], 3),
        f"step_s_T{Tmax}": round(p_plain["step_s"], 2),
        f"step_s_T{Tmax}_ckpt": round(p_ckpt["step_s"], 2),
        "linear_r2": _rounded(line_fit_r2([r["T"] for r in plain], [r["peak_mb"] for r in plain])),
        "linear_r2_ckpt": _rounded(line_fit_r2([r["T"] for r in ckpt], [r["peak_mb"] for r in ckpt])),
    }
    if len(args.frames) >= 3:
        t0, t1, t2 = sorted(args.frames)[:3]
        by_t = {r["T"]: r["peak_mb"] for r in plain}
        summary["slope_ratio"] = round(((by_t[t2] - by_t[t1]) / (t2 - t1)) / ((by_t[t1] - by_t[t0]) / (t1 - t0)), 3)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
