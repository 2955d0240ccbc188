"""Peak GPU memory and FLOPs of full-size inference per stage, default and lean mode, computed exactly without a GPU.

    python benchmarks/inference_cost.py [--height 576 --width 1024 --frames 110 --window 110 --overlap 25]
                                        [--decode-chunk-size 8] [--steps 5] [--dtype float16] [--modes default,lean]

The released architectures (``full_size.py``) are built on the ``meta`` device and put in their inference
precisions by :class:`GeometryCrafterPipeline` itself; each stage then runs the networks' calls the pipeline makes,
at its shapes, under :class:`live_bytes.LiveBytes` with the fused attention CUDA takes (``live_bytes``) and under
PyTorch's ``FlopCounterMode`` (matrix products, convolutions and attention; 2 FLOPs per multiply-add):

- encode: one chunk of ``decode_chunk_size`` frames through CLIP, the SVD VAE encoder (video and disparity) and the
  point-map residual encoder (one frame at a time in lean mode, as the pipeline does);
- unet: one UNet pass over a window (``determ``; one Euler step of ``diff`` takes the same memory, with 12 input
  channels);
- decode: one chunk through the point-map decoder (lean: frame-local blocks frame by frame, blends in place).

A stage's peak = the weights on the device during it (every network in the default mode; in lean mode the
networks of ``LEAN_OFFLOADED`` only inside their own stage) + its inputs + the peak of live tensors it allocates.
The default mode also keeps the prior and the decoded maps of the whole video on the device (13 bytes per input
pixel each: float32 points or focal/depth maps and a bool mask); lean mode keeps them on the host. The figures
are what ``torch.cuda.max_memory_allocated`` counts, less allocator block rounding and cuDNN / cuBLAS workspaces;
the CUDA context (about 0.5 GB) is outside it too. The prior network itself (MoGe) is not included.

FLOPs of the whole video: encode and decode scale with the frames (their temporal layers are linear in frames),
the UNet runs once per window of :func:`plan_windows` (``diff``: once per Euler step, its own 12-channel UNet).
Each network runs in the precision the pipeline gives it (``precision``), which decides which GPU throughput
applies.

The last line is one JSON object: ``peak_gib`` per mode, the stage that sets it, every stage's figures, and
``tflop`` (per frame of each stage, per video of each variant).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from diffusers.utils import logging as diffusers_logging
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from full_size import full_components  # noqa: E402
from live_bytes import LiveBytes, fused_attention, tensor_bytes  # noqa: E402

from gcrafter.models.conditioning import added_time_ids, encode_point_map, encode_video_latents  # noqa: E402
from gcrafter.pipeline import GeometryCrafterPipeline  # noqa: E402
from gcrafter.pipeline.acceleration import LEAN_OFFLOADED, lean_networks  # noqa: E402
from gcrafter.pipeline.stitching import plan_windows  # noqa: E402

GIB = 2**30
MAP_BYTES_PER_PIXEL = 13  # float32 x3 (points) or x2 + x1 (focal maps + log depth) and a bool mask
DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32}


def _measure(fn, *inputs: torch.Tensor) -> tuple[int, int, int]:
    """``(bytes of inputs, peak bytes allocated by fn(*inputs), FLOPs of fn(*inputs))``."""
    with torch.no_grad(), fused_attention(), LiveBytes() as m, FlopCounterMode(display=False) as f:
        fn(*inputs)
    return tensor_bytes(inputs), m.peak, f.get_total_flops()


def stage_costs(pipe: GeometryCrafterPipeline, h: int, w: int, window: int, chunk: int, lean: bool) -> dict:
    """Per stage: ``{"networks": [...], "inputs": bytes, "activations": bytes}`` at processing size ``h x w``."""
    dev, dt, lh, lw = pipe.device, pipe.dtype, h // pipe.vae_scale_factor, w // pipe.vae_scale_factor
    per_frame = 1 if lean else None
    lean_networks(pipe.unet, pipe.point_map_vae, lean)
    try:
        def encode(video, residual, disparity):
            pipe.clip(video)
            encode_video_latents(pipe.vae, video, per_frame)
            encode_point_map(pipe.point_map_vae, pipe.vae, residual, disparity, per_frame)

        enc = _measure(encode, torch.empty(chunk, 3, h, w, device=dev, dtype=dt),
                       torch.empty(chunk, 4, h, w, device=dev), torch.empty(chunk, h, w, device=dev))
        ids = added_time_ids(1, pipe.unet, (7.0, 127.0, 0.0), dtype=dt, device=dev)  # [1, 3]
        den = pipe.denoiser
        unet = _measure(lambda p, v, e: den.deterministic(p, v, e, ids),
                        *[torch.empty(1, window, 4, lh, lw, device=dev, dtype=dt) for _ in range(2)],
                        torch.empty(1, window, pipe.unet.config.cross_attention_dim, device=dev, dtype=dt))
        dec = _measure(lambda z: pipe.point_map_vae.decode(z, num_frames=chunk),
                       torch.empty(chunk, 4, lh, lw, device=dev))
    finally:
        lean_networks(pipe.unet, pipe.point_map_vae, False)
    return {"encode": {"networks": ["clip", "vae", "point_map_vae"], "inputs": enc[0], "activations": enc[1],
                       "flops": enc[2]},
            "unet": {"networks": ["unet"], "inputs": unet[0], "activations": unet[1], "flops": unet[2]},
            "decode": {"networks": ["point_map_vae"], "inputs": dec[0], "activations": dec[1], "flops": dec[2]}}


def mode_table(pipe: GeometryCrafterPipeline, args, lean: bool) -> dict:
    """Stage -> GiB figures of one mode, and the peak."""
    nets = {name: getattr(pipe, name) for name in ("unet", "clip", "vae", "point_map_vae")}
    weights = {name: tensor_bytes([*net.parameters(), *net.buffers()]) for name, net in nets.items()}
    maps = 0 if lean else args.frames * args.height * args.width * MAP_BYTES_PER_PIXEL
    out = {}
    for stage, c in stage_costs(pipe, args.height, args.width, args.window, args.decode_chunk_size, lean).items():
        on_device = [n for n in weights if not lean or n not in LEAN_OFFLOADED or n in c["networks"]]
        held = maps * (2 if stage == "decode" else 1)  # the prior's maps, and at decode the decoded ones too
        parts = {"weights": sum(weights[n] for n in on_device), "video_maps": held, "inputs": c["inputs"],
                 "activations": c["activations"]}
        out[stage] = {**{k: round(v / GIB, 3) for k, v in parts.items()}, "total": round(sum(parts.values()) / GIB, 3),
                      "tflop": round(c["flops"] / 1e12, 4)}
    peak_stage = max(out, key=lambda s: out[s]["total"])
    return {"peak_gib": out[peak_stage]["total"], "peak_stage": peak_stage, "stages": out}


def _flop_counts(fn, *inputs: torch.Tensor) -> dict[str, int]:
    """FLOPs of ``fn(*inputs)`` per module path (``"Global"``: all of them)."""
    with torch.no_grad(), fused_attention(), FlopCounterMode(display=False, depth=None) as f:
        fn(*inputs)
    return {k: sum(v.values()) for k, v in f.get_flop_counts().items()}


def unet_parts(counts: dict[str, int]) -> dict:
    """Shares of one UNet pass's FLOPs (``counts`` from :func:`_flop_counts`): self-attention (``attn1``),
    cross-attention to the one CLIP token per frame (``attn2``), feed-forward (``ff``), and the rest (convolutions
    of the ResNet blocks, projections)."""
    total = counts["Global"]
    parts = {name: sum(v for k, v in counts.items() if k.endswith(suffix))
             for name, suffix in (("self_attention", ".attn1"), ("cross_attention", ".attn2"), ("feed_forward", ".ff"))}
    parts["convolutions_and_other"] = total - sum(parts.values())
    return {k: round(v / total, 4) for k, v in parts.items()}


def flop_table(pipe: GeometryCrafterPipeline, diff_pipe: GeometryCrafterPipeline, args) -> dict:
    """FLOPs of each network per frame, of the whole video per variant, and of the parts of a UNet pass
    (``{"per_frame", "video", "share", "precision", "unet_parts"}``; TFLOP and fractions)."""
    dev, dt, h, w, C = pipe.device, pipe.dtype, args.height, args.width, args.decode_chunk_size
    lh, lw = h // pipe.vae_scale_factor, w // pipe.vae_scale_factor
    video = torch.empty(C, 3, h, w, device=dev, dtype=dt)
    residual, disparity = torch.empty(C, 4, h, w, device=dev), torch.empty(C, h, w, device=dev)
    per_frame = {
        "clip": _flop_counts(pipe.clip, video)["Global"] / C,
        "svd_encoder_video": _flop_counts(lambda v: encode_video_latents(pipe.vae, v), video)["Global"] / C,
        "prior_encoders": _flop_counts(lambda r, d: encode_point_map(pipe.point_map_vae, pipe.vae, r, d),
                                       residual, disparity)["Global"] / C,  # SVD encoder on the disparity + residual
        "decoder": _flop_counts(lambda z: pipe.point_map_vae.decode(z, num_frames=C),
                                torch.empty(C, 4, lh, lw, device=dev))["Global"] / C,
    }
    ids = added_time_ids(1, pipe.unet, (7.0, 127.0, 0.0), dtype=dt, device=dev)  # [1, 3]
    t = torch.ones(1, device=dev)
    D = pipe.unet.config.cross_attention_dim
    plan = plan_windows(args.frames, args.window, args.overlap)
    unet, parts = {}, None
    for variant, p in (("determ", pipe), ("diff", diff_pipe)):
        cin, per_len = p.unet.config.in_channels, {}
        for n in sorted({e - s for s, e in plan.spans}, reverse=True):
            x = torch.empty(1, n, cin, lh, lw, device=dev, dtype=dt)  # [1, n, 8 | 12, h', w']
            emb = torch.empty(1, n, D, device=dev, dtype=dt)  # [1, n, D]
            counts = _flop_counts(lambda a, b, p=p: p.denoiser.model_output(a, t, b, ids), x, emb)
            per_len[n] = counts["Global"]
            parts = parts or unet_parts(counts)  # the longest window of determ
        passes = 1 if variant == "determ" else args.steps
        unet[variant] = passes * sum(per_len[e - s] for s, e in plan.spans)
    T = args.frames
    video_flops = {v: {**{k: f * T for k, f in per_frame.items()}, "unet": unet[v]} for v in unet}
    precision = {"clip": pipe.dtype, "svd_encoder_video": next(pipe.vae.parameters()).dtype,
                 "prior_encoders": next(pipe.vae.parameters()).dtype, "unet": pipe.dtype, "decoder": torch.float32}
    return {
        "per_frame": {**{k: round(f / 1e12, 4) for k, f in per_frame.items()},
                      **{f"unet_{v}": round(u / T / 1e12, 4) for v, u in unet.items()}},
        "video": {v: round(sum(f.values()) / 1e12, 2) for v, f in video_flops.items()},
        "share": {v: {k: round(x / sum(f.values()), 4) for k, x in f.items()} for v, f in video_flops.items()},
        "precision": {k: str(d).removeprefix("torch.") for k, d in precision.items()},
        "unet_parts": parts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--height", type=int, default=576)
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=110)
    ap.add_argument("--window", type=int, default=110)
    ap.add_argument("--overlap", type=int, default=25)
    ap.add_argument("--decode-chunk-size", type=int, default=8)
    ap.add_argument("--steps", type=int, default=5, help="diff: Euler steps (UNet passes per window)")
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="float16")
    ap.add_argument("--modes", default="default,lean")
    args = ap.parse_args()
    args.window = min(args.window, args.frames)
    diffusers_logging.set_verbosity_error()  # its note on casting a model with .to(dtype), once per network
    t0 = time.perf_counter()
    comps = full_components("determ", "meta")
    pipe = GeometryCrafterPipeline(comps, "meta", DTYPES[args.dtype])
    print(f"GeometryCrafter inference cost, released architectures, {args.dtype}, {args.frames} frames "
          f"{args.height}x{args.width}, window {args.window}, decode chunk {args.decode_chunk_size} (GiB: exact "
          "tensor bytes on the meta device; TFLOP: PyTorch's FLOP counter)")
    result = {}
    for mode in [m for m in args.modes.split(",") if m]:
        result[mode] = mode_table(pipe, args, lean=mode == "lean")
        print(f"\n{mode} mode: peak {result[mode]['peak_gib']:.2f} GiB ({result[mode]['peak_stage']})")
        print(f"{'stage':<8} {'weights':>8} {'maps':>8} {'inputs':>8} {'activ.':>8} {'total':>8} {'TFLOP':>9}")
        for stage, r in result[mode]["stages"].items():
            print(f"{stage:<8} {r['weights']:>8.2f} {r['video_maps']:>8.2f} {r['inputs']:>8.2f} "
                  f"{r['activations']:>8.2f} {r['total']:>8.2f} {r['tflop']:>9.2f}")
    diff_pipe = GeometryCrafterPipeline(full_components("diff", "meta", shared=comps), "meta", DTYPES[args.dtype])
    flops = flop_table(pipe, diff_pipe, args)
    print(f"\nFLOPs of the video ({args.frames} frames; diff: {args.steps} steps)")
    print(f"{'network':<18} {'precision':<9} {'TFLOP/frame':>15} {'determ %':>9} {'diff %':>7}  (unet: determ / diff)")
    for net, prec in flops["precision"].items():
        per = (flops["per_frame"][net] if net != "unet"
               else f"{flops['per_frame']['unet_determ']:.3f} / {flops['per_frame']['unet_diff']:.3f}")
        per = f"{per:.3f}" if isinstance(per, float) else per
        print(f"{net:<18} {prec:<9} {per:>15} {100 * flops['share']['determ'][net]:>9.1f} "
              f"{100 * flops['share']['diff'][net]:>7.1f}")
    print(f"{'video TFLOP':<18} {'':<9} {'':>15} {flops['video']['determ']:>9.0f} {flops['video']['diff']:>7.0f}")
    print("UNet pass: " + ", ".join(f"{k.replace('_', ' ')} {100 * v:.1f} %" for k, v in flops["unet_parts"].items()))
    line = {"height": args.height, "width": args.width, "frames": args.frames, "window": args.window,
            "overlap": args.overlap, "decode_chunk_size": args.decode_chunk_size, "steps": args.steps,
            "dtype": args.dtype, "peak_gib": {m: r["peak_gib"] for m, r in result.items()},
            "peak_stage": {m: r["peak_stage"] for m, r in result.items()},
            "stages": {m: r["stages"] for m, r in result.items()}, "tflop": flops,
            "seconds": round(time.perf_counter() - t0, 1)}
    print(json.dumps(line))


if __name__ == "__main__":
    main()
