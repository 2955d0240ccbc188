"""``gcrafter-infer``: point maps for a video, a frame folder or a whole benchmark.

    gcrafter-infer VIDEO --out DIR [--model-dir D] [--svd-dir S] [--variant {diff,determ}] [--prior {moge,flat}]
                   [--height H --width W | --max-res N] [--downsample-ratio R] [--window 110 --overlap 25]
                   [--decode-chunk-size 8] [--steps 5] [--seed 42] [--process-length -1 --process-stride 1]
                   [--low-memory] [--lean] [--compile] [--device D] [--dtype T] [--ply-every K [--glb]] [--tiny-random]
    gcrafter-infer --benchmark BENCH/NAME --out PRED [...]     # <PRED>/<NAME>/<seq>/<st>_<ed>_rgb.npz, resumable
    gcrafter-infer --write-tiny-models DIR                     # DIR/model + DIR/svd, tiny random, released layouts

Bad input (flags, frames, output location) is reported before any model is loaded, see
:mod:`gcrafter.cli.checks` (set ``GCRAFTER_DEBUG=1`` for tracebacks). Writes ``<name>.npz`` (``point_map`` float16 [T, H, W, 3], ``mask`` bool [T, H, W], plus ``intrinsics`` [T, 4]
pixels, ``nf`` [T, 2] and ``focal`` [T]), ``<name>_disp.mp4`` and ``<name>_ply/<name>_<frame>.ply`` (with ``--glb`` also ``<name>_glb/<name>_<frame>.glb``). Bad input
ends with a one-line error naming the problem and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gcrafter.cli.checks import (
    add_input_flags,
    check_benchmark_outputs,
    check_even_frames,
    check_infer_args,
    check_output_dir,
    clean_stale_staging,
    temp_root,
)
from gcrafter.export import StreamingNpzWriter, npz_is_complete, write_disparity_video, write_glb, write_ply
from gcrafter.export.staging import StagingDir
from gcrafter.models.pmap_recovery import intrinsics_from_nf
from gcrafter.pipeline import (
    GeometryCrafterPipeline,
    InferenceOptions,
    InputError,
    open_source,
    processing_size,
)
from gcrafter.pipeline.resize import upsample_results
from gcrafter.pipeline.sources import DownsampledSource, FrameSource
from gcrafter.pipeline.tiny import write_tiny_components

__all__ = ["BENCHMARK_SETTINGS", "benchmark_entries", "build_parser", "main", "run_benchmark", "run_video"]

log = logging.getLogger("gcrafter.infer")

# Released evaluation/run_batch.sh inference sizes (H, W) and downsample ratios; run.sh: per-frame focal.
# DIODE has no released setting: its 768x1024 images are already multiples of 64, so they run at native size
# (no resize), as the released run.py does when --height/--width are not given.
BENCHMARK_SETTINGS: dict[str, dict] = {
    "monkaa": {"height": 512, "width": 960, "downsample_ratio": 1.0},
    "gmu_kitchens": {"height": 512, "width": 960, "downsample_ratio": 1.0},
    "sintel": {"height": 448, "width": 896, "downsample_ratio": 1.0},
    "kitti": {"height": 384, "width": 768, "downsample_ratio": 1.0},
    "scannet": {"height": 512, "width": 640, "downsample_ratio": 1.0},
    "ddad": {"height": 384, "width": 640, "downsample_ratio": 3.0},
    "diode": {"height": 768, "width": 1024, "downsample_ratio": 1.0},
}
ASPECT_RANGE = (0.5, 2.0)  # W / H of MoGe's training crops; the released app refuses others, run.py does not
DTYPES = {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}


class _Exit(Exception):
    """A one-line user error (exit code 2)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gcrafter-infer",
        description="GeometryCrafter inference: temporally consistent point maps from a video.",
    )
    p.add_argument("video", nargs="?", help="video file (mp4/mov/avi/...) or a folder of frames")
    p.add_argument("--out", help="output folder (with --benchmark: the predictions root PRED)")
    p.add_argument("--benchmark", metavar="BENCH/NAME", help="run over a benchmark folder's filename_list.txt")
    p.add_argument("--write-tiny-models", metavar="DIR", help="write tiny random components to DIR/model, DIR/svd")
    g = p.add_argument_group("model")
    g.add_argument("--model-dir", help="folder with point_map_vae/ and unet_<variant>/ (released or exported)")
    g.add_argument("--svd-dir", help="Stable Video Diffusion folder (vae/, image_encoder/, feature_extractor/, scheduler/)")
    g.add_argument("--variant", choices=("diff", "determ"), default="diff")
    g.add_argument("--tiny-random", action="store_true", help="tiny random components (smoke runs, no weights)")
    g.add_argument("--prior", choices=("moge", "flat"), default="moge")
    g.add_argument("--prior-checkpoint", help="MoGe v1 checkpoint (model.pt) for --prior moge")
    g.add_argument("--device", default=None, help="cuda, cuda:1, cpu (default: cuda if available)")
    g.add_argument("--dtype", choices=("auto", *DTYPES), default="auto", help="UNet/CLIP precision (auto: fp16 on GPU)")
    r = p.add_argument_group("resolution")
    r.add_argument("--height", type=int)
    r.add_argument("--width", type=int)
    r.add_argument("--max-res", type=int, help="scale the longer side down to at most N (then multiples of 64)")
    r.add_argument("--downsample-ratio", type=float, default=None, help="shrink frames by R before the pipeline")
    w = p.add_argument_group("windows and sampling")
    w.add_argument("--window", type=int, default=110)
    w.add_argument("--overlap", type=int, default=25)
    w.add_argument("--decode-chunk-size", type=int, default=8)
    w.add_argument("--steps", type=int, default=5, help="Euler steps (diff variant)")
    w.add_argument("--guidance-scale", type=float, default=1.0)
    w.add_argument("--seed", type=int, default=42)
    w.add_argument("--focal", choices=("fixed", "per-frame"), default=None,
                   help="one focal for the video (default) or per frame (default with --benchmark)")
    w.add_argument("--no-force-projection", action="store_true",
                   help="keep the decoder's per-pixel rays instead of a pooled focal (run.py --force_projection False)")
    w.add_argument("--use-extract-interp", action="store_true",
                   help="nearest-exact resize of the decoded maps to the input size (run.py --use_extract_interp True)")
    f = p.add_argument_group("frames and memory")
    f.add_argument("--process-length", type=int, default=-1)
    f.add_argument("--process-stride", type=int, default=1)
    f.add_argument("--low-memory", action="store_true", help="keep priors and intermediates on the CPU")
    f.add_argument("--prior-cache", choices=("auto", "memory", "disk", "recompute"), default="auto",
                   help="long videos: keep the first pass's prior in memory or on disk, or run it again "
                        "(auto: memory up to 4 GiB, else recompute)")
    f.add_argument("--tmp-dir", help="folder for temporary memory maps (default: system temp)")
    s = p.add_argument_group("speed (GPU)")
    s.add_argument("--compile", action="store_true",
                   help="torch.compile the UNet, the point-map decoder and the VAE encoders")
    s.add_argument("--lean", action="store_true",
                   help="memory-lean mode: networks on the GPU only while they run, intermediates on the CPU")
    o = p.add_argument_group("outputs")
    o.add_argument("--ply-every", type=int, default=25, help="write a PLY every K-th frame (0: none)")
    o.add_argument("--glb", action="store_true", help="also a GLB (glTF) of each of those frames")
    o.add_argument("--no-disparity-video", action="store_true")
    o.add_argument("--compress", action="store_true", help="deflate the npz (as np.savez_compressed)")
    o.add_argument("--overwrite", action="store_true", help="--benchmark: redo clips whose npz exists")
    o.add_argument("--quiet", action="store_true", help="no progress bars")
    add_input_flags(p)
    return p


# -- setup -------------------------------------------------------------------------------------------------


def _device_dtype(args) -> tuple[torch.device, torch.dtype]:
    dev = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise _Exit(f"--device {args.device}: CUDA is not available on this machine")
    if args.dtype == "auto":
        return dev, torch.float16 if dev.type == "cuda" else torch.float32
    if dev.type == "cpu" and args.dtype == "fp16":
        log.warning("--dtype fp16 on the CPU is slow and may be unsupported; consider bf16 or fp32")
    return dev, DTYPES[args.dtype]


def load_pipeline(args, tmp: Path) -> GeometryCrafterPipeline:
    """The pipeline of ``--tiny-random`` or ``--model-dir`` (exactly one; :func:`_validate` checked)."""
    if args.tiny_random:
        model_dir, svd_dir = write_tiny_components(tmp / "tiny", seed=0)
        log.warning("--tiny-random: tiny random components (outputs are meaningless; for smoke runs only)")
    else:
        model_dir, svd_dir = Path(args.model_dir), args.svd_dir
    device, dtype = _device_dtype(args)
    pipe = GeometryCrafterPipeline.from_pretrained(model_dir, svd_dir, variant=args.variant, device=device, dtype=dtype)
    return pipe.compile() if args.compile else pipe


def load_prior(args):
    from gcrafter.models.priors import get_prior

    if args.prior == "moge":
        return get_prior("moge", checkpoint=args.prior_checkpoint, chunk_size=args.decode_chunk_size)
    return get_prior(args.prior)


def _check_aspect(source: FrameSource, prior_name: str) -> None:
    aspect = source.width / source.height
    if prior_name == "moge" and not ASPECT_RANGE[0] <= aspect <= ASPECT_RANGE[1]:
        log.warning("%s: aspect ratio W/H = %.3f is outside [%s, %s], the range MoGe was trained on and the "
                    "released app accepts; run.py processes it anyway, and so do we (crop the video for a "
                    "better prior)", source.name, aspect, *ASPECT_RANGE)


# -- one video ---------------------------------------------------------------------------------------------


def open_checked(video: str | Path, args, settings: dict | None = None) -> tuple[FrameSource, FrameSource]:
    """``(base, source)``: the frames as read and as fed to the pipeline (after ``--downsample-ratio``), checked
    for readability, frame count and (with the MoGe prior) aspect ratio before any model is loaded."""
    settings = settings or {}
    base = open_source(video, args.process_stride, args.process_length, allow_short=args.allow_short_video,
                       allow_corrupt=args.allow_corrupt_frames)
    ratio = settings.get("downsample_ratio", args.downsample_ratio or 1.0)
    source = DownsampledSource(base, ratio) if ratio > 1.0 else base
    check_even_frames(source)
    _check_aspect(source, args.prior)
    T = source.count()
    if T > args.window and args.overlap >= args.window:
        raise InputError(f"{source.name}: {T} frames need windows of --window {args.window} frames, and --overlap "
                         f"must be smaller than that, got {args.overlap}")
    return base, source


def run_video(
    pipe: GeometryCrafterPipeline,
    prior,
    video: str | Path,
    npz_path: Path,
    args,
    settings: dict | None = None,
    exports: bool = True,
    sources: tuple[FrameSource, FrameSource] | None = None,
) -> dict:
    """Infer one video into ``npz_path`` (+ exports next to it); returns a summary dict."""
    settings = settings or {}
    base, source = sources or open_checked(video, args, settings)
    H0, W0 = base.height, base.width
    T = source.count()
    m = pipe.size_multiple
    if "height" in settings:
        h, w = processing_size(source.height, source.width, settings["height"], settings["width"], multiple=m)
    else:  # without --height/--width: the video's own size, before --downsample-ratio (released run.py)
        h, w = processing_size(base.height, base.width, args.height, args.width, args.max_res, multiple=m)
    focal = args.focal or settings.get("focal", "fixed")
    opts = InferenceOptions(
        height=h, width=w, window_size=args.window, overlap=args.overlap, decode_chunk_size=args.decode_chunk_size,
        num_inference_steps=args.steps, guidance_scale=args.guidance_scale, force_fixed_focal=focal == "fixed",
        low_memory=args.low_memory, prior_cache=args.prior_cache, tmp_dir=args.tmp_dir, progress=not args.quiet,
        lean=args.lean, force_projection=not args.no_force_projection, use_extract_interp=args.use_extract_interp,
    )
    torch.manual_seed(args.seed)
    gen = torch.Generator(pipe.device).manual_seed(args.seed)
    log.info("%s: %d frames %dx%d -> input %dx%d -> processing %dx%d (%s focal)", video, T, H0, W0, source.height,
             source.width, h, w, focal)
    t0 = time.perf_counter()
    writer = StreamingNpzWriter(npz_path, T, H0, W0, compress=args.compress)
    nfs = []
    try:
        for chunk in pipe.iter_results(source, prior, opts, gen):
            pts, msk = upsample_results(chunk.points, chunk.mask, H0, W0)
            writer.write(chunk.start, pts.numpy(), msk.numpy())
            nfs.append(chunk.nf)
        nf = torch.cat(nfs)  # [T, 2]
        K = intrinsics_from_nf(nf, H0, W0, input_size=(source.height, source.width))  # [T, 4]
        writer.add_array("intrinsics", K.numpy().astype(np.float32))
        writer.add_array("nf", nf.numpy().astype(np.float32))
        writer.add_array("focal", K[:, 0].numpy().astype(np.float32))
        writer.add_array("process_stride", np.int32(args.process_stride))  # the video's frames it holds (viewer,
        writer.add_array("process_length", np.int32(args.process_length))  # poses: export.frame_selection)
    except BaseException:
        writer.abort()
        raise
    seconds = time.perf_counter() - t0
    outputs = {"npz": str(npz_path)}
    try:
        if exports:
            outputs.update(_exports(writer, base, npz_path, args))
    finally:
        writer.close()
    return {"video": str(video), "frames": T, "input": [H0, W0], "processing": [h, w], "seconds": round(seconds, 3),
            "seconds_per_frame": round(seconds / T, 4), "stages": pipe.timer.summary(), "outputs": outputs}


def _exports(writer: StreamingNpzWriter, base: FrameSource, npz_path: Path, args) -> dict:
    out: dict = {}
    T = writer.shape[0]
    stem = npz_path.stem
    if not args.no_disparity_video:

        def chunks():
            for a in range(0, T, 16):
                yield (torch.from_numpy(np.asarray(writer.point_map[a : a + 16, ..., 2], dtype=np.float32)),
                       torch.from_numpy(np.asarray(writer.mask[a : a + 16])))

        out["disparity_video"] = str(write_disparity_video(npz_path.with_name(f"{stem}_disp.mp4"), chunks, base.fps))
    if args.ply_every > 0:
        frames = list(range(0, T, args.ply_every))
        colors = base.frames_at(frames)
        ply_dir = npz_path.with_name(f"{stem}_ply")
        files, glbs = [], []
        for t in frames:
            rgb = colors[t].permute(1, 2, 0).numpy()  # [H, W, 3] in [0, 1]
            f = ply_dir / f"{stem}_{t:06d}.ply"
            pts, msk = np.asarray(writer.point_map[t], dtype=np.float32), np.asarray(writer.mask[t])
            write_ply(f, pts, rgb, msk)
            files.append(str(f))
            if args.glb:
                g = npz_path.with_name(f"{stem}_glb") / f"{stem}_{t:06d}.glb"
                if write_glb(g, pts, rgb, msk):
                    glbs.append(str(g))
        out["ply"] = files
        if args.glb:
            out["glb"] = glbs
    return out


# -- benchmark ---------------------------------------------------------------------------------------------


def benchmark_entries(bench: Path) -> list:
    """The clips of ``bench/filename_list.txt``; :class:`_Exit` naming an unknown NAME or a bad list (checked
    before any model is loaded)."""
    from gcrafter.eval.gt import GTError, read_filename_list

    if not bench.is_dir():
        raise _Exit(f"--benchmark {bench}: no such folder")
    if bench.name not in BENCHMARK_SETTINGS:
        raise _Exit(f"--benchmark {bench}: unknown benchmark {bench.name!r}; expected a folder named one of "
                    f"{', '.join(BENCHMARK_SETTINGS)}")
    try:
        return read_filename_list(bench)
    except GTError as e:
        raise _Exit(str(e)) from e


def run_benchmark(pipe: GeometryCrafterPipeline, prior, bench: Path, pred_root: Path, args,
                  entries: list | None = None) -> dict:
    """All clips of ``bench/filename_list.txt`` (``entries``, default: read it) into
    ``pred_root/<NAME>/...npz``; existing complete ones are kept."""
    name = bench.name
    if entries is None:
        entries = benchmark_entries(bench)
    settings = dict(BENCHMARK_SETTINGS[name], focal="per-frame")  # run.sh: --force_fixed_focal False
    done = skipped = failed = 0
    for entry in entries:
        out = pred_root / name / entry.prediction
        if not args.overwrite and npz_is_complete(out):
            skipped += 1
            continue
        video = bench / entry.video
        try:
            summary = run_video(pipe, prior, video, out, args, settings, exports=False)
        except InputError as e:
            failed += 1
            log.error("skipping %s: %s", entry.video, e)
            continue
        done += 1
        print(f"{entry.video}: {summary['frames']} frames in {summary['seconds']:.1f} s", flush=True)
    if failed:
        log.error("%s: %d of %d clips failed (see above)", name, failed, len(entries))
    return {"benchmark": name, "clips": len(entries), "done": done, "skipped_existing": skipped, "failed": failed}


# -- entry point -------------------------------------------------------------------------------------------


def _validate(args, parser: argparse.ArgumentParser) -> None:
    if args.write_tiny_models:
        return
    if bool(args.video) == bool(args.benchmark):
        parser.error("give either VIDEO or --benchmark BENCH/NAME")
    if not args.out:
        parser.error("--out is required")
    if args.benchmark and (args.height or args.width or args.max_res or args.downsample_ratio):
        parser.error("--benchmark uses the released per-dataset sizes; drop --height/--width/--max-res/--downsample-ratio")
    if (args.height is None) != (args.width is None):
        parser.error("--height and --width go together")
    if args.height is not None and args.max_res is not None:
        parser.error("give either --height/--width or --max-res, not both")
    if args.ply_every < 0:
        parser.error(f"--ply-every must be >= 0, got {args.ply_every}")
    if args.glb and args.ply_every == 0:
        parser.error("--glb writes the frames of --ply-every K; K is 0")
    if args.downsample_ratio is not None and not math.isfinite(args.downsample_ratio):
        parser.error("--downsample-ratio must be a finite number")
    if args.tiny_random and args.model_dir:
        parser.error("--tiny-random and --model-dir are exclusive")
    if not args.tiny_random and not args.model_dir:
        parser.error("no model: pass --model-dir DIR (point_map_vae/ + unet_<variant>/) or --tiny-random")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _validate(args, parser)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not os.environ.get("GCRAFTER_DEBUG"):  # diffusers/transformers loading chatter (accelerate, dtype casts)
        import diffusers.utils.logging as dlog
        import transformers.utils.logging as tlog

        dlog.set_verbosity_error()
        tlog.set_verbosity_error()
    from gcrafter.models.priors import PriorUnavailable

    try:
        if args.write_tiny_models:
            check_output_dir(args.write_tiny_models, "--write-tiny-models")
            m, s = write_tiny_components(args.write_tiny_models)
            print(f"tiny random components: --model-dir {m} --svd-dir {s}")
            return 0
        check_infer_args(args)
        clean_stale_staging([args.out, temp_root(args.tmp_dir)])  # left behind by killed runs
        with StagingDir(temp_root(args.tmp_dir), "infer") as tmp:
            if args.video and not Path(args.video).exists():
                raise InputError(f"{args.video}: no such file or folder")
            entries = benchmark_entries(Path(args.benchmark)) if args.benchmark else None
            out = Path(args.out)
            if entries is not None:
                check_benchmark_outputs(out, Path(args.benchmark).name, entries)
            sources = open_checked(args.video, args) if args.video else None
            prior = load_prior(args)  # models load only after every input check
            pipe = load_pipeline(args, Path(tmp))
            if args.benchmark:
                result = run_benchmark(pipe, prior, Path(args.benchmark), out, args, entries)
                print(json.dumps(result))
                return 1 if result["failed"] else 0
            # released run.py: basename.split('.')[0] ("clip.v2.mp4" -> "clip.npz")
            video = Path(args.video)
            src_name = (video.name.split(".")[0] or video.stem) if video.is_file() else video.name
            summary = run_video(pipe, prior, args.video, out / f"{src_name}.npz", args, sources=sources)
            print(json.dumps(summary))
            return 0
    except (InputError, FileNotFoundError, PriorUnavailable, _Exit, ValueError) as e:
        if os.environ.get("GCRAFTER_DEBUG"):
            raise
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"gcrafter-infer: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
