"""Training step time and peak memory per GPU of the four stages, at full architecture size (random weights).

    python benchmarks/train_step.py [--stages vae1,vae2,unet1,unet2] [--checkpointing both] [--compile both]
                                    [--height 320 --width 640] [--steps 3] [--device cuda]
    python benchmarks/train_step.py --tiny          # tiny models at 64x128 on the CPU (CI-sized)

Stages, as the released configs and the paper train them (``conf/experiment``, ``conf/model``), each at its
longest clip and the per-device batch of the paper's global batch on 8 GPUs (64 / 8 / 8 / 8):

| stage | task           | frames | batch/GPU | trained                         |
|-------|----------------|--------|-----------|---------------------------------|
| vae1  | VAEStage1Task  | 1      | 8         | point-map VAE encoder + decoder |
| vae2  | VAEStage2Task  | 8      | 1         | decoder temporal layers         |
| unet1 | UNetStage1Task | 25     | 1         | whole UNet                      |
| unet2 | UNetStage2Task | 110    | 1         | UNet temporal layers            |

Networks: SVD-xt UNet (1.52 B), SVD-xt VAE, CLIP ViT-H/14, the released point-map VAE (``full_size``); UNet
stage 2 loads a stage-1 export, as in training. One step = the task's own forward and loss (frozen encoders,
targets, prior latents included), backward, gradient clipping at 1.0, AdamW; on CUDA in the stage's precision
(``stage.precision`` of its experiment file: ``32-true`` for the VAE stages, bf16 autocast for the UNet stages'
``bf16-mixed``), float32 on the CPU. Every configuration runs in its own subprocess: one warm-up step
(with ``--compile`` also the compilation, reported as ``warmup_s``), then the median of ``--steps`` timed steps.
Peak memory: ``torch.cuda.max_memory_allocated`` from the start (weights, gradients, optimiser state and
activations; what the GPU must hold), or on the CPU the process's peak RSS above its RSS after setup. A
configuration that runs out of memory is reported as such. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import inspect
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

STAGES = {  # name: (frames, per-device batch)
    "vae1": (1, 8), "vae2": (8, 1), "unet1": (25, 1), "unet2": (110, 1),
}
EXPERIMENTS = {"vae1": "vae_stage1", "vae2": "vae_stage2", "unet1": "unet_stage1", "unet2": "unet_stage2"}
CONF = Path(__file__).resolve().parents[1] / "conf"


def stage_precision(stage: str) -> str:
    """``stage.precision`` of the stage's composed experiment (the experiment file is a diff of ``train.yaml``):
    what it trains in on GPUs (``32-true``, ``bf16-mixed``)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"+experiment={EXPERIMENTS[stage]}"])
    GlobalHydra.instance().clear()
    return str(cfg.stage.precision)
TINY_FRAMES = {"vae1": (1, 2), "vae2": (4, 1), "unet1": (4, 1), "unet2": (8, 1)}


def optimizer_step(loss: torch.Tensor, opt: torch.optim.Optimizer, params, device: torch.device) -> None:
    """One bare training update after the loss: backward, clip the gradient norm to 1, step; waits for the GPU
    so a step's time is the time of its work."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, 1.0)
    opt.step()
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def _full_unet_kwargs() -> dict:
    """diffusers' ``UNetSpatioTemporalConditionModel`` defaults (= SVD-xt's UNet) as explicit kwargs."""
    from diffusers import UNetSpatioTemporalConditionModel

    sig = inspect.signature(UNetSpatioTemporalConditionModel.__init__)
    return {k: p.default for k, p in sig.parameters.items() if k not in ("self", "in_channels", "cross_attention_dim")}


def _svd_node(tiny: bool) -> dict:
    from full_size import CLIP_VIT_H_CONFIG

    from gcrafter.models.svd_vae import SVD_XT_VAE_CONFIG
    from gcrafter.models.tiny import TINY_CLIP, TINY_SVD_VAE

    if tiny:
        return {"dir": None, "tiny_vae": dict(TINY_SVD_VAE), "tiny_image_encoder": dict(TINY_CLIP)}
    return {"dir": None, "tiny_vae": dict(SVD_XT_VAE_CONFIG), "tiny_image_encoder": dict(CLIP_VIT_H_CONFIG)}


def _pmap_node(tiny: bool) -> dict:
    from full_size import RELEASED_PMAP_VAE_CONFIG

    from gcrafter.models.tiny import TINY_PMAP_VAE

    return dict(TINY_PMAP_VAE if tiny else RELEASED_PMAP_VAE_CONFIG)


def _batch(B: int, T: int, H: int, W: int) -> dict:
    """A clip batch in the data contract: a slanted plane with a box, sky on top."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    d = 1.0 + 3.0 * (1.0 - v / H)
    d = torch.where(((u - W / 2).abs() < W / 6) & ((v - H / 2).abs() < H / 5), torch.full_like(d, 0.8), d)
    m = v > 0.2 * H
    depth = torch.where(m, d, torch.zeros_like(d)).expand(B, T, H, W).contiguous()  # [B, T, H, W]
    g = torch.Generator().manual_seed(0)
    return {
        "rgb": (torch.rand(B, T, 3, H, W, generator=g) * 255).to(torch.uint8),  # [B, T, 3, H, W]
        "depth": (depth / depth[m.expand_as(depth)].mean()).half(),
        "mask": m.expand(B, T, H, W).contiguous(),
        "K": torch.tensor([W * 0.8, W * 0.8, (W - 1) / 2, (H - 1) / 2]).expand(B, T, 4).contiguous(),
        "key": [f"bench/{b}/000000" for b in range(B)],
    }


def _prepare_exports(workdir: Path, tiny: bool, variant: str, device: str) -> dict:
    """Predecessor exports the later stages start from (random weights): a VAE export and a UNet stage-1 export."""
    from gcrafter.models.priors import get_prior
    from gcrafter.tasks.unet import UNetStage1Task
    from gcrafter.tasks.vae import VAEStage1Task

    opt = functools.partial(torch.optim.AdamW, lr=1e-4)
    vae_dir, unet_dir = workdir / "vae_export", workdir / f"unet1_export_{variant}"
    on_device = torch.device(device) if device.startswith("cuda") else contextlib.nullcontext()

    def make_unet1() -> None:
        if not (unet_dir / f"unet_{variant}" / "config.json").is_file():
            with on_device:
                UNetStage1Task(svd=_svd_node(tiny), unet={"tiny": {} if tiny else _full_unet_kwargs()},
                               prior=get_prior("flat"), optimizer=opt, variant=variant,
                               init_from=str(vae_dir)).export(unet_dir)

    if not (vae_dir / "point_map_vae" / "config.json").is_file():
        torch.manual_seed(0)
        with on_device:
            VAEStage1Task(svd=_svd_node(tiny), pmap_vae=_pmap_node(tiny), optimizer=opt).export(vae_dir)
    return {"vae": str(vae_dir), "unet1": str(unet_dir), "make_unet1": make_unet1}


def build_task(stage: str, args, workdir: Path):
    from gcrafter.models.priors import get_prior
    from gcrafter.tasks.unet import UNetStage1Task, UNetStage2Task
    from gcrafter.tasks.vae import VAEStage1Task, VAEStage2Task

    ck = bool(args.ckpt)
    opt = functools.partial(torch.optim.AdamW, lr=1e-4 if stage.startswith("vae") else 1e-5)
    vae_dir, unet_dir = workdir / "vae_export", workdir / f"unet1_export_{args.variant}"
    torch.manual_seed(0)
    if stage == "vae1":
        return VAEStage1Task(svd=_svd_node(args.tiny), pmap_vae=_pmap_node(args.tiny), optimizer=opt,
                             gradient_checkpointing=ck)
    if stage == "vae2":
        return VAEStage2Task(svd=_svd_node(args.tiny), pmap_vae=_pmap_node(args.tiny), optimizer=opt,
                             gradient_checkpointing=ck, init_from=str(vae_dir))
    unet = {"tiny": {} if args.tiny else _full_unet_kwargs()}
    cls = UNetStage1Task if stage == "unet1" else UNetStage2Task
    init = str(vae_dir) if stage == "unet1" else str(unet_dir)
    return cls(svd=_svd_node(args.tiny), unet=unet, prior=get_prior("flat"), optimizer=opt, variant=args.variant,
               gradient_checkpointing=ck, init_from=init)


def _loss(task, stage: str, batch: dict) -> torch.Tensor:
    if stage.startswith("vae"):
        return task.step(batch, "train")[0]
    _, inputs = task.encode(batch)
    return task.loss(inputs, "train")[0]


def worker(args) -> dict:
    """One configuration in this process."""
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    workdir = Path(args.workdir)
    stage = args.stage
    # stage-1 networks are initialised on the GPU itself (a 1.5 B UNet initialises in seconds there)
    with torch.device(device) if device.type == "cuda" and stage in ("vae1", "unet1") else contextlib.nullcontext():
        task = build_task(stage, args, workdir)
    task = task.to(device)
    task.train()
    params = task.trainable_parameters()
    opt = task.configure_optimizers()
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    T, B = args.frames, args.batch
    batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in _batch(B, T, args.height, args.width).items()}
    loss_fn = torch.compile(functools.partial(_loss, task, stage)) if args.compile else functools.partial(
        _loss, task, stage)
    bf16 = device.type == "cuda" and stage_precision(stage) == "bf16-mixed"  # the VAE stages train in 32-true
    amp = torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16)
    base_rss = _rss_mib()

    def one_step() -> float:
        t0 = time.perf_counter()
        with amp:
            loss = loss_fn(batch)
        optimizer_step(loss, opt, params, device)
        return time.perf_counter() - t0

    warm = one_step()
    times = [one_step() for _ in range(args.steps)]
    peak = (torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda"
            else max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base_rss, 0.0) / 1024)
    return {"stage": stage, "frames": T, "batch": B, "checkpointing": bool(args.ckpt), "compile": bool(args.compile),
            "precision": "bf16-mixed" if bf16 else "32-true",
            "step_s": round(statistics.median(times), 4), "warmup_s": round(warm, 3), "peak_gib": round(peak, 3),
            "trainable_m": round(sum(p.numel() for p in params) / 1e6, 2), "status": "ok"}


def run_worker(args, stage: str, ckpt: bool, comp: bool) -> dict:
    frames, batch = (TINY_FRAMES if args.tiny else STAGES)[stage]
    cmd = [sys.executable, __file__, "--worker", "--stage", stage, "--frames", str(frames), "--batch", str(batch),
           "--ckpt", str(int(ckpt)), "--compile-on", str(int(comp)), "--device", args.device, "--height",
           str(args.height), "--width", str(args.width), "--steps", str(args.steps), "--threads", str(args.threads),
           "--workdir", args.workdir, "--variant", args.variant] + (["--tiny"] if args.tiny else [])
    row = {"stage": stage, "frames": frames, "batch": batch, "checkpointing": ckpt, "compile": comp}
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {**row, "status": f"timeout {args.timeout} s"}
    if out.returncode:
        err = out.stderr.strip().splitlines()
        oom = "out of memory" in out.stderr.lower() or "OutOfMemoryError" in out.stderr
        return {**row, "status": "out of memory" if oom else f"failed: {err[-1] if err else out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _modes(flag: str) -> list[bool]:
    return {"off": [False], "on": [True], "both": [False, True]}[flag]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="tiny models at 64x128 (CPU, CI-sized)")
    p.add_argument("--stages", default="vae1,vae2,unet1,unet2")
    p.add_argument("--checkpointing", choices=("off", "on", "both"), default="both")
    p.add_argument("--compile", choices=("off", "on", "both"), default="both")
    p.add_argument("--variant", choices=("diff", "determ"), default="diff")
    p.add_argument("--height", type=int, default=None, help="default 320 (64 with --tiny)")
    p.add_argument("--width", type=int, default=None, help="default 640 (128 with --tiny)")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--timeout", type=int, default=900, help="seconds per configuration")
    p.add_argument("--workdir", default=None)
    # worker
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--stage", help=argparse.SUPPRESS)
    p.add_argument("--frames", type=int, help=argparse.SUPPRESS)
    p.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    p.add_argument("--ckpt", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--compile-on", dest="compile_on", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    args.height = args.height or (64 if args.tiny else 320)
    args.width = args.width or (128 if args.tiny else 640)
    if args.worker:
        args.compile = bool(args.compile_on)
        print(json.dumps(worker(args)))
        return
    stages = [s for s in args.stages.split(",") if s]
    for s in stages:
        if s not in STAGES:
            p.error(f"--stages: unknown stage {s!r}; expected some of {', '.join(STAGES)}")
    with tempfile.TemporaryDirectory() as tmp:
        args.workdir = args.workdir or tmp
        exports = _prepare_exports(Path(args.workdir), args.tiny, args.variant, args.device)
        if "unet2" in stages:
            exports["make_unet1"]()
        rows = []
        for s in stages:
            for ck in _modes(args.checkpointing):
                for comp in _modes(args.compile):
                    rows.append(run_worker(args, s, ck, comp))
                    print("row " + json.dumps(rows[-1]), flush=True)  # kept in the log if the run is cut short
    gpu = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else None
    print(f"Training step, {'tiny' if args.tiny else 'full-size'} models, {args.height}x{args.width}, "
          f"{args.device}{f' ({gpu})' if gpu else ''}, UNet variant {args.variant}, median of {args.steps} steps")
    print(f"{'stage':<6} {'T':>4} {'B':>3} {'ckpt':>5} {'compile':>8} {'step s':>8} {'warm-up s':>10} "
          f"{'peak GiB':>9}  status")
    for r in rows:
        ok = r["status"] == "ok"
        print(f"{r['stage']:<6} {r['frames']:>4} {r['batch']:>3} {str(r['checkpointing']):>5} {str(r['compile']):>8} "
              f"{r['step_s'] if ok else '-':>8} {r['warmup_s'] if ok else '-':>10} {r['peak_gib'] if ok else '-':>9}"
              f"  {r['status']}")
    print(json.dumps({"device": args.device, "gpu": gpu, "tiny": args.tiny, "resolution": [args.height, args.width],
                      "variant": args.variant, "rows": rows}))


if __name__ == "__main__":
    main()
