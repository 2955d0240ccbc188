"""Point-map VAE training step: Lightning task vs a bare PyTorch loop, and stage-2 memory vs clip length.

    python benchmarks/vae_step.py [--size tiny|released] [--height 64 --width 128] [--batch 2] [--steps 6]
                                  [--clips 1,2,4,8] [--device cpu|cuda]

Every measurement runs in its own subprocess on the same model (seeded) and the same batch:

* ``lightning``: ``Trainer.fit`` of :class:`VAEStage1Task` / :class:`VAEStage2Task` (logging, hooks, bad-batch
  guard, gradient clipping) over a loader repeating one compact batch, ``make_targets`` in
  ``on_after_batch_transfer``;
* ``bare``: the same task's forward and objective in a plain loop (``make_targets``, AdamW, clipping).

Step time is the median interval between consecutive step starts after ``--warmup`` steps, as wall time
and as process CPU time (robust to other load on the CPU). Peak memory is the subprocess's peak RSS above its
RSS after setup (CPU) or ``torch.cuda.max_memory_allocated`` (CUDA). Prints a table; the last line is one
JSON object.
"""

from __future__ import annotations

import argparse
import functools
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from train_step import optimizer_step

from gcrafter.models.svd_vae import SVD_XT_VAE_CONFIG
from gcrafter.models.tiny import TINY_PMAP_VAE, TINY_SVD_VAE

TINY_SVD = {"dir": None, "tiny_vae": dict(TINY_SVD_VAE)}
TINY_PMAP = dict(TINY_PMAP_VAE)
RELEASED_PMAP = {**TINY_PMAP, "enc_down_block_types": ["DownEncoderBlock2D"] * 4,
                 "enc_block_out_channels": [128, 256, 512, 512], "enc_layers_per_block": 2,
                 "dec_block_out_channels": [128, 256, 512, 512], "dec_layers_per_block": 2}
RELEASED_SVD = {"dir": None, "tiny_vae": dict(SVD_XT_VAE_CONFIG)}  # SVD-XT VAE architecture, random weights


def rss_mb() -> float:
    """Current resident set size (MB), from /proc (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def compact_batch(B: int, T: int, H: int, W: int) -> dict:
    """A clip batch in the batch contract: a slanted plane with a box, sky on top."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    d = 1.0 + 3.0 * (1.0 - v / H)
    d = torch.where(((u - W / 2).abs() < W / 6) & ((v - H / 2).abs() < H / 5), torch.full_like(d, 0.8), d)
    m = v > 0.2 * H
    depth = torch.where(m, d, torch.zeros_like(d)).expand(B, T, H, W).contiguous()
    return {
        "rgb": (torch.rand(B, T, 3, H, W) * 255).to(torch.uint8),
        "depth": (depth / depth[m.expand_as(depth)].mean()).half(),
        "mask": m.expand(B, T, H, W).contiguous(),
        "K": torch.tensor([W * 0.8, W * 0.8, (W - 1) / 2, (H - 1) / 2]).expand(B, T, 4).contiguous(),
        "key": [f"bench/{b}/000000" for b in range(B)],
    }


def build_task(stage: int, size: str, workdir: Path):
    from gcrafter.tasks.vae import VAEStage1Task, VAEStage2Task

    torch.manual_seed(0)
    svd, pmap = (TINY_SVD, TINY_PMAP) if size == "tiny" else (RELEASED_SVD, RELEASED_PMAP)
    opt = functools.partial(torch.optim.AdamW, lr=1e-4)
    if stage == 1:
        return VAEStage1Task(svd=svd, pmap_vae=pmap, optimizer=opt)
    export = workdir / f"stage1_export_{size}"
    if not (export / "point_map_vae").is_dir():
        VAEStage1Task(svd=svd, pmap_vae=pmap, optimizer=opt).export(export)
    return VAEStage2Task(svd=svd, pmap_vae=pmap, optimizer=opt, init_from=str(export))


def worker(args) -> dict:
    """One measurement in this process; returns its figures."""
    import lightning as L
    from torch.utils.data import DataLoader

    from gcrafter.data.targets import make_targets

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    task = build_task(args.stage, args.size, Path(args.workdir)).to(device)
    batch = compact_batch(args.batch, args.frames, args.height, args.width)
    starts_wall: list[float] = []
    starts_cpu: list[float] = []

    def mark() -> None:
        starts_wall.append(time.perf_counter())
        starts_cpu.append(time.process_time())

    base_rss = rss_mb()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    n = args.warmup + args.steps
    if args.mode == "lightning":
        class Repeat(L.LightningDataModule):
            def train_dataloader(self):
                return DataLoader([batch] * (n + 1), batch_size=None)

            def on_after_batch_transfer(self, b, dataloader_idx):
                return {**b, "targets": make_targets(b)}

        class Timer(L.Callback):
            def on_train_batch_start(self, trainer, pl_module, b, batch_idx):
                mark()

        trainer = L.Trainer(accelerator=device.type, devices=1, max_steps=n + 1, logger=False,
                            enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                            limit_val_batches=0, gradient_clip_val=1.0, callbacks=[Timer()], log_every_n_steps=1)
        trainer.fit(task, datamodule=Repeat())
    else:
        task.train()
        opt = task.configure_optimizers()
        opt = opt["optimizer"] if isinstance(opt, dict) else opt
        params = task.trainable_parameters()
        for _ in range(n + 1):
            mark()
            b = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
            b["targets"] = make_targets(b)
            loss, _, _ = task.step(b, "train")
            optimizer_step(loss, opt, params, device)
    wall = [b - a for a, b in zip(starts_wall, starts_wall[1:])][args.warmup:]
    cpu = [b - a for a, b in zip(starts_cpu, starts_cpu[1:])][args.warmup:]
    peak = (torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda"
            else max(peak_rss_mb() - base_rss, 0.0))
    return {"mode": args.mode, "stage": args.stage, "frames": args.frames, "step_s": statistics.median(wall),
            "cpu_s": statistics.median(cpu), "peak_mb": peak, "steps": len(wall)}


def run_worker(args, **over) -> dict:
    cmd = [sys.executable, __file__, "--worker"]
    for k, v in {**vars(args), **over}.items():
        if k in ("worker", "clips"):
            continue
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"worker {over} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--size", choices=("tiny", "released"), default="tiny")
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--frames", type=int, default=1)
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--clips", default="1,2,4,8", help="stage-2 clip lengths for the memory table")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--workdir", default=None)
    p.add_argument("--mode", default="bare")
    p.add_argument("--stage", type=int, default=1)
    p.add_argument("--worker", action="store_true")
    args = p.parse_args()
    if args.worker:
        print(json.dumps(worker(args)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        args.workdir = args.workdir or tmp
        rows = []
        for stage, frames in ((1, 1), (2, max(int(c) for c in args.clips.split(",")) // 2 or 1)):
            for mode in ("bare", "lightning"):
                rows.append(run_worker(args, mode=mode, stage=stage, frames=frames,
                                       batch=args.batch if stage == 1 else 1))
        clips = [run_worker(args, mode="lightning", stage=2, frames=int(t), batch=1) for t in args.clips.split(",")]
    print(f"VAE training step, {args.size} model, {args.height}x{args.width}, device {args.device}, "
          f"{args.steps} timed steps after {args.warmup} warm-up")
    print(f"{'stage':>5} {'frames':>6} {'mode':>10} {'step s':>8} {'cpu s':>8} {'peak MB':>8}")
    for r in rows:
        print(f"{r['stage']:>5} {r['frames']:>6} {r['mode']:>10} {r['step_s']:>8.3f} {r['cpu_s']:>8.3f} {r['peak_mb']:>8.1f}")
    overhead = {}
    for stage in (1, 2):
        bare, lit = (next(r for r in rows if r["stage"] == stage and r["mode"] == m) for m in ("bare", "lightning"))
        overhead[stage] = (lit["step_s"] / bare["step_s"], lit["cpu_s"] / bare["cpu_s"])
        print(f"stage {stage}: lightning / bare = {overhead[stage][0]:.3f} (wall), {overhead[stage][1]:.3f} (cpu)")
    print("\nstage 2 (lightning, batch 1): peak memory vs clip length")
    print(f"{'T':>4} {'step s':>8} {'peak MB':>8}")
    for r in clips:
        print(f"{r['frames']:>4} {r['step_s']:>8.3f} {r['peak_mb']:>8.1f}")
    print(json.dumps({
        "device": args.device, "size": args.size, "resolution": [args.height, args.width],
        "stage1_bare_s": round(rows[0]["step_s"], 4), "stage1_lightning_s": round(rows[1]["step_s"], 4),
        "stage1_overhead_wall": round(overhead[1][0], 4), "stage1_overhead_cpu": round(overhead[1][1], 4),
        "stage2_overhead_wall": round(overhead[2][0], 4), "stage2_overhead_cpu": round(overhead[2][1], 4),
        "stage2_peak_mb": {str(r["frames"]): round(r["peak_mb"], 1) for r in clips},
    }))


if __name__ == "__main__":
    main()
