"""Peak GPU memory and FLOPs of one training step of each stage at full size and its per-device batch, without a GPU.

    python benchmarks/train_memory.py [--stages vae1,vae2,unet1,unet2] [--checkpointing both]
                                      [--height 320 --width 640] [--variant diff]
    python benchmarks/train_memory.py --tiny      # tiny models at 64x128 (CI-sized)

The stage's task is built as ``train_step.py`` builds it (released architectures, random weights), on PyTorch's
``meta`` device, and two steps run under :class:`live_bytes.LiveBytes` (the second has the optimiser's state):
forward and loss, backward, AdamW. The figure is what ``torch.cuda.max_memory_allocated`` counts from the start
(weights, gradients, optimiser state, activations), less allocator rounding and cuDNN / cuBLAS workspaces.

- VAE stages: the task's whole step (targets, frozen SVD encoder, L_identity through the frozen SVD decoder,
  losses) in float32, their precision (``32-true``): exact.
- UNet stages: the task's EDM loss on conditioning of the batch's shapes (the frozen encoders run before it under
  ``no_grad``; their weights are counted, their transient is not), in ``fp32`` and in their precision,
  ``bf16-mixed``. CUDA autocast cannot run without a CUDA device; :func:`emulated_autocast` makes its casts for
  the layers that hold the memory (linear and convolution inputs in bf16, group and layer norm in float32), and
  the bf16 weight casts, float32 master weights, gradients and AdamW moments are added by their sizes. That row
  is an emulation, close but not exact; ``gpu_suite.sh`` measures the real figure.

``tflop_per_step``: PyTorch's ``FlopCounterMode`` over one more step (forward, backward, and the recomputation of
checkpointed layers; 2 FLOPs per multiply-add), counted apart from the memory. Stage 2 of the UNet trains only
``temporal_parameters`` (``UNetStage2Task.freeze_for_stage``). The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import torch
import torch.nn.functional as F
from diffusers.utils import logging as diffusers_logging
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from live_bytes import LiveBytes, fused_attention, tensor_bytes  # noqa: E402
from train_step import STAGES, TINY_FRAMES, _batch, _loss, _prepare_exports, build_task, stage_precision  # noqa: E402

from gcrafter.tasks.unet import UNetStage2Task  # noqa: E402
from gcrafter.tasks.unet_inputs import UNetInputs  # noqa: E402

GIB = 2**30


_LOW = ("linear", "conv1d", "conv2d", "conv3d")  # CUDA autocast: inputs (and weights) cast to the low dtype
_FP32 = ("group_norm", "layer_norm")  # CUDA autocast: computed in float32


@contextmanager
def emulated_autocast(fp32_ops: tuple[str, ...] = _FP32):
    """CUDA autocast's casts for the layers that carry a UNet's memory, made in ``torch.nn.functional`` (above
    autograd, so the tensors saved for backward are the casts, as under autocast): linear and convolution inputs
    cast to their weights' dtype (the weights, in bf16, stand for autocast's weight casts); group and layer norm
    computed in float32 (``fp32_ops``; CPU autocast has none of them). Everything else runs in its inputs' dtype,
    as autocast leaves it."""
    def low(fn):
        return lambda input, weight, *a, **k: fn(input.to(weight.dtype), weight, *a, **k)

    def fp32(fn):
        up = lambda x: x.float() if torch.is_tensor(x) and x.is_floating_point() else x  # noqa: E731
        return lambda input, *a, **k: fn(up(input), *[up(x) for x in a], **{n: up(x) for n, x in k.items()})

    originals = {name: getattr(F, name) for name in _LOW + fp32_ops}
    for name in _LOW:
        setattr(F, name, low(originals[name]))
    for name in fp32_ops:
        setattr(F, name, fp32(originals[name]))
    try:
        yield
    finally:
        for name, fn in originals.items():
            setattr(F, name, fn)


def _steps(task, step_fn, params, steps: int = 2) -> tuple[int, float]:
    """``(peak bytes allocated over steps training steps, FLOPs of one more step)``; weights made before are not in
    the peak. The FLOPs are forward, backward and any recomputation of checkpointed layers; they are counted
    apart, since the FLOP counter's module hooks keep tensors alive that checkpointing would free."""
    opt = torch.optim.AdamW(params, lr=1e-5)

    def step():
        loss = step_fn()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    with fused_attention(), LiveBytes() as m:
        for _ in range(steps):
            step()
    with fused_attention(), FlopCounterMode(display=False) as f:
        step()
    return m.peak, f.get_total_flops()


def _meta_task(stage: str, ckpt: bool, args, workdir: Path):
    ns = argparse.Namespace(ckpt=ckpt, tiny=args.tiny, variant=args.variant)
    with torch.device("meta"):
        task = build_task("unet1" if stage == "unet2" else stage, ns, workdir)  # stage 2: stage 1 re-frozen
    task.to("meta").train()
    if stage == "unet2":
        UNetStage2Task.freeze_for_stage(task)
    return task


def vae_rows(stage: str, ckpt: bool, args, workdir: Path) -> list[dict]:
    task = _meta_task(stage, ckpt, args, workdir)
    T, B = (TINY_FRAMES if args.tiny else STAGES)[stage]
    batch = {k: v.to("meta") if torch.is_tensor(v) else v for k, v in _batch(B, T, args.height, args.width).items()}
    weights = tensor_bytes(task.parameters())
    peak, flops = _steps(task, lambda: _loss(task, stage, batch), task.trainable_parameters())
    return [{"precision": "fp32", "weights_gib": weights / GIB, "peak_gib": (weights + peak) / GIB,
             "tflop_per_step": flops / 1e12}]


def unet_rows(stage: str, ckpt: bool, args, workdir: Path) -> list[dict]:
    rows = []
    for precision, dtype in (("fp32", torch.float32), ("bf16-mixed", torch.bfloat16)):
        task = _meta_task(stage, ckpt, args, workdir)
        T, B = (TINY_FRAMES if args.tiny else STAGES)[stage]
        scale = 2 ** (len(task.svd_vae.config.block_out_channels) - 1)
        h, w, D = args.height // scale, args.width // scale, task.unet.config.cross_attention_dim
        video, prior, target = (torch.empty(B, T, 4, h, w, device="meta") for _ in range(3))  # [B, T, 4, h, w]
        inputs = UNetInputs(video, torch.empty(B, T, D, device="meta"), prior, target)  # embeddings [B, T, D]
        params = task.trainable_parameters()
        all_unet, n_train = sum(p.numel() for p in task.unet.parameters()), sum(p.numel() for p in params)
        others = tensor_bytes(p for n, p in task.named_parameters() if not n.startswith("unet."))
        task.unet.to(dtype)
        mixed = dtype != torch.float32
        with emulated_autocast() if mixed else contextlib.nullcontext():
            peak, flops = _steps(task, lambda task=task, inputs=inputs: task.loss(inputs, "train")[0], params)
        weights = others + 4 * all_unet  # frozen encoders, and the UNet's float32 (master) weights
        if mixed:  # + the bf16 weight casts; gradients (2 -> 4 bytes) and AdamW moments (4 -> 8 bytes) in float32
            peak += 2 * all_unet + 2 * n_train + 4 * n_train
        rows.append({"precision": precision, "weights_gib": weights / GIB, "peak_gib": (weights + peak) / GIB,
                     "trainable_m": n_train / 1e6, "tflop_per_step": flops / 1e12})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiny", action="store_true", help="tiny models at 64x128 (CI-sized)")
    ap.add_argument("--stages", default="vae1,vae2,unet1,unet2")
    ap.add_argument("--checkpointing", choices=("off", "on", "both"), default="both")
    ap.add_argument("--variant", choices=("diff", "determ"), default="diff")
    ap.add_argument("--height", type=int, default=None, help="default 320 (64 with --tiny)")
    ap.add_argument("--width", type=int, default=None, help="default 640 (128 with --tiny)")
    args = ap.parse_args()
    args.height = args.height or (64 if args.tiny else 320)
    args.width = args.width or (128 if args.tiny else 640)
    stages = [s for s in args.stages.split(",") if s]
    for s in stages:
        if s not in STAGES:
            ap.error(f"--stages: unknown stage {s!r}; expected some of {', '.join(STAGES)}")
    diffusers_logging.set_verbosity_error()
    modes = {"off": [False], "on": [True], "both": [False, True]}[args.checkpointing]
    rows, t0 = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        _prepare_exports(Path(tmp), args.tiny, args.variant, "cpu")  # the VAE export the later stages start from
        for stage in stages:
            T, B = (TINY_FRAMES if args.tiny else STAGES)[stage]
            for ckpt in modes:
                rows_of = vae_rows if stage.startswith("vae") else unet_rows
                for r in rows_of(stage, ckpt, args, Path(tmp)):
                    r = {"stage": stage, "frames": T, "batch": B, "checkpointing": ckpt,
                         "trains_in": stage_precision(stage), **{k: round(v, 3) if isinstance(v, float) else v
                                                                 for k, v in r.items()}}
                    rows.append(r)
                    print("row " + json.dumps(r), flush=True)
    print(f"\nTraining step memory, {'tiny' if args.tiny else 'full-size'} models, {args.height}x{args.width}, "
          f"per-device batch (GiB: exact tensor bytes on the meta device; TFLOP per step: PyTorch's FLOP counter)")
    print(f"{'stage':<6} {'T':>4} {'B':>3} {'ckpt':>5} {'trains in':>10} {'counted in':>10} {'weights':>8} {'peak':>8} "
          f"{'TFLOP':>8}")
    for r in rows:
        print(f"{r['stage']:<6} {r['frames']:>4} {r['batch']:>3} {str(r['checkpointing']):>5} {r['trains_in']:>10} "
              f"{r['precision']:>10} {r['weights_gib']:>8.2f} {r['peak_gib']:>8.2f} {r['tflop_per_step']:>8.2f}")
    print(json.dumps({"tiny": args.tiny, "resolution": [args.height, args.width], "variant": args.variant,
                      "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
