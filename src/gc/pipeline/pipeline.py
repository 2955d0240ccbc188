"""GeometryCrafter inference: video -> temporally consistent point maps, matching the released pipelines.

Stages (released ``determ_ppl.py`` / ``diff_ppl.py``):

1. per-frame prior at the input resolution, post-processed with whole-video statistics
   (:mod:`gcrafter.models.prior_post`), then resized to the processing size;
2. frames resized (bicubic + antialias) to the processing size, in [-1, 1]: per-frame CLIP embeddings, SVD video
   latents (unscaled) and prior latents (scaled), all in chunks of ``decode_chunk_size`` frames;
3. the UNet over windows of ``window_size`` frames overlapping by ``overlap`` (:mod:`.stitching`): one pass for
   ``determ`` (``-F(cat[prior, video]; 1.6378)``), Euler sampling for ``diff`` (rotated shared noise, overlap
   re-noised from the previous window at the first step), overlap latents blended linearly;
4. point-map VAE decoding in chunks of ``decode_chunk_size`` frames (each a temporal clip), resized back to the
   input size, focal pooled per video or per frame (:mod:`gcrafter.models.pmap_recovery`).

Memory is bounded by one window: frames are read in chunks, conditioning is computed for the frames a window
needs and dropped when no later window needs them, and final latents are decoded as soon as the next window can
no longer change them. A video that fits in one window runs in one pass with exactly the released whole-video
operations. A longer one takes two passes: the first runs the prior to gather its whole-video statistics, the
second runs the windows on the prior's output kept from the first pass (in host memory when it fits in
``PRIOR_MEMORY_BYTES``, else the prior runs again; ``prior_cache`` chooses); with one focal for the whole video
the decoded depth waits in a temporary memory map until the focal is known.

Precision and speed (GPU): the UNet, CLIP and the SVD VAE encoder run in ``dtype`` (fp16 by default on CUDA, as
released); the point-map VAE always runs in float32 (as released). Attention goes through PyTorch's
``scaled_dot_product_attention`` (flash / memory-efficient kernels on CUDA). :meth:`GeometryCrafterPipeline.compile`
compiles the UNet, the point-map decoder and the VAE encoders. ``InferenceOptions(lean=True)`` keeps every network
on the GPU only while it runs, chunks the UNet's feed-forward layers and runs the point-map decoder's frame-local
blocks frame by frame (:mod:`.acceleration`; ``docs/inference.md`` states its peak memory).
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from diffusers.utils.torch_utils import randn_tensor
from tqdm.auto import tqdm

from gcrafter.export.staging import StagingDir
from gcrafter.models.conditioning import added_time_ids, encode_point_map, encode_video_latents
from gcrafter.models.edm import EDMDenoiser
from gcrafter.models.pmap_recovery import (
    FocalAccumulator,
    nf_maps,
    points_from_nf,
    pool_focal_fixed,
    pool_focal_per_frame,
    resize_decoded,
)
from gcrafter.models.prior_post import (
    PriorStats,
    PriorStatsAccumulator,
    apply_prior_stats,
    prior_stats_whole,
    resize_prior_maps,
    sanitize_prior,
)

from .acceleration import LEAN_OFFLOADED, lean_networks, resident, use_sdpa_attention
from .components import Components, load_components
from .profiling import StageTimer
from .resize import resize_video
from .sources import FrameSource, TensorSource
from .stitching import LatentStitcher, WindowPlan, plan_windows, renoise_overlap, rotate_noise
from .window_buffer import WindowBuffer

__all__ = ["GeometryCrafterPipeline", "InferenceOptions", "InferenceResult", "ResultChunk"]

log = logging.getLogger(__name__)

Prior = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
PRIOR_CACHES = ("auto", "memory", "disk", "recompute")
PRIOR_MEMORY_BYTES = 4 * 2**30  # prior_cache="auto": keep the first pass's prior in host memory up to this size


@dataclass
class InferenceOptions:
    """Knobs of one run (released ``run.py`` defaults). ``height``/``width`` = processing size (None: input).

    ``whole_video``: None picks one pass when the video fits in one window (exact whole-video statistics) and
    two streamed passes otherwise; True forces the whole-video path (all frames in memory), False streaming.
    ``prior_cache``: for streamed videos, ``"memory"`` keeps the prior's raw output of the first pass in host
    memory (13 bytes per input pixel), ``"disk"`` in a temporary memory map, ``"recompute"`` runs the prior again
    in the second pass; ``"auto"`` is ``memory`` up to ``PRIOR_MEMORY_BYTES``, else ``recompute``.
    ``lean``: the memory-lean mode (implies ``low_memory``): the UNet, CLIP and the SVD VAE are on the device only
    while they run; the encoders, the UNet's feed-forward layers and the point-map decoder's frame-local blocks
    run a frame at a time; same outputs, more host-device traffic.
    """

    height: int | None = None
    width: int | None = None
    window_size: int = 110
    overlap: int = 25
    decode_chunk_size: int = 8
    num_inference_steps: int = 5
    guidance_scale: float = 1.0
    noise_aug_strength: float = 0.02
    force_projection: bool = True
    force_fixed_focal: bool = True
    use_extract_interp: bool = False
    low_memory: bool = False
    whole_video: bool | None = None
    prior_cache: str = "auto"
    lean: bool = False
    tmp_dir: str | None = None
    progress: bool = True


@dataclass
class ResultChunk:
    """Consecutive output frames ``[start, start + n)`` at the input resolution (CPU)."""

    start: int
    points: torch.Tensor  # [n, H, W, 3] float32
    mask: torch.Tensor  # [n, H, W] bool
    nf: torch.Tensor  # [n, 2] float32: the pooled (nfx, nfy) used for the frame


@dataclass
class InferenceResult:
    points: torch.Tensor  # [T, H, W, 3]
    mask: torch.Tensor  # [T, H, W]
    nf: torch.Tensor  # [T, 2]


def _bar(total: int, desc: str, enabled: bool) -> tqdm:
    return tqdm(total=total, desc=desc, unit="frame", disable=not enabled, leave=False, dynamic_ncols=True)


class GeometryCrafterPipeline:
    """Video -> point maps with the released determ / diff pipelines (see the module docstring).

    ``device``: where the networks run; ``dtype``: precision of the UNet, CLIP and the SVD VAE encoder (None:
    fp16 on CUDA, as released, float32 elsewhere; an SVD VAE with ``force_upcast`` encodes in float32, as released). The point-map VAE always runs in float32 (as released).
    """

    def __init__(self, components: Components, device: str | torch.device = "cpu", dtype: torch.dtype | None = None):
        if getattr(components.point_map_vae, "representation", "decoupled") != "decoupled":
            raise ValueError("the inference pipeline needs a decoupled point-map VAE (heads imap, log z, mask); "
                             "got the cuboid ablation")
        self.variant = components.variant
        self.device = torch.device(device)
        dtype = dtype or (torch.float16 if self.device.type == "cuda" else torch.float32)
        self.dtype = dtype
        # released: an fp16 SVD VAE whose config says force_upcast (SVD-xt's does) encodes in float32
        upcast = dtype == torch.float16 and getattr(components.vae.config, "force_upcast", False)
        self.vae = components.vae.to(self.device, torch.float32 if upcast else dtype)
        self.point_map_vae = components.point_map_vae.to(self.device, torch.float32)
        self.clip = components.clip.to(self.device)
        self.clip.image_encoder.to(dtype)
        self.unet = components.unet.to(self.device, dtype)
        use_sdpa_attention(self.unet, self.point_map_vae)
        self.scheduler = components.scheduler
        self.compiled = False
        self.timer = StageTimer(self.device)
        self.prior_nonfinite = 0  # prior points marked invalid because they were not finite
        self.max_buffered_frames = 0  # most frames of conditioning held at once in the last run

    # -- construction ------------------------------------------------------------------------------------

    @classmethod
    def from_pretrained(
        cls,
        model_dir: str | Path,
        svd_dir: str | Path | None = None,
        variant: str = "determ",
        device: str | torch.device | None = None,
        dtype: torch.dtype | None = None,
    ) -> GeometryCrafterPipeline:
        """Load ``model_dir/{point_map_vae, unet_<variant>}`` and the SVD parts of ``svd_dir`` (see components)."""
        dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        dt = dtype or (torch.float16 if dev.type == "cuda" else torch.float32)
        return cls(load_components(model_dir, svd_dir, variant), dev, dt)

    def compile(self, **kwargs) -> GeometryCrafterPipeline:
        """``torch.compile`` the forward of the UNet, the point-map decoder and the two VAE encoders (the SVD one
        and the point-map residual one; in ``determ`` the encoders carry more FLOPs than the UNet). ``kwargs`` go
        to ``torch.compile``.

        Compilation happens on the first call with each new input shape (a shorter last window or decode chunk
        compiles once more); the benchmark reports that warm-up separately.
        """
        if not self.compiled:
            for net in (self.unet, self.point_map_vae.decoder, self.point_map_vae.encoder, self.vae.encoder):
                net.forward = torch.compile(net.forward, **kwargs)
            self.compiled = True
        return self

    @property
    def denoiser(self) -> EDMDenoiser:
        """The EDM steps (deterministic pass, sampler step) around ``self.unet`` (a view of it, not a copy)."""
        return EDMDenoiser(self.unet)

    @property
    def vae_scale_factor(self) -> int:
        return 2 ** (len(self.vae.config.block_out_channels) - 1)

    @property
    def size_multiple(self) -> int:
        """Processing sizes must be multiples of this: VAE x UNet downsampling (64 for the released models)."""
        return self.vae_scale_factor * 2 ** (len(self.unet.config.block_out_channels) - 1)

    @property
    def scaling_factor(self) -> float:
        return float(self.vae.config.scaling_factor)

    # -- public API --------------------------------------------------------------------------------------

    @torch.no_grad()
    def __call__(
        self,
        frames: torch.Tensor,
        prior: Prior,
        height: int | None = None,
        width: int | None = None,
        window_size: int = 110,
        overlap: int = 25,
        decode_chunk_size: int = 8,
        force_fixed_focal: bool = True,
        num_inference_steps: int = 5,
        generator: torch.Generator | None = None,
        **options,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``frames [T, 3, H, W]`` in [0, 1] -> ``(point_map [T, H, W, 3] float32, valid_mask [T, H, W] bool)``.

        Whole-video path (exactly the released operations); extra keyword ``options`` are
        :class:`InferenceOptions` fields (``guidance_scale``, ``low_memory``, ``force_projection``, ...).
        """
        opts = InferenceOptions(
            height=height, width=width, window_size=window_size, overlap=overlap, decode_chunk_size=decode_chunk_size,
            force_fixed_focal=force_fixed_focal, num_inference_steps=num_inference_steps, whole_video=True,
        )
        opts = replace(opts, **options)
        res = self.infer(TensorSource(frames), prior, opts, generator)
        return res.points, res.mask

    @torch.no_grad()
    def infer(
        self, source: FrameSource, prior: Prior, opts: InferenceOptions, generator: torch.Generator | None = None
    ) -> InferenceResult:
        """All result chunks of :meth:`iter_results` concatenated."""
        chunks = list(self.iter_results(source, prior, opts, generator))
        return InferenceResult(
            torch.cat([c.points for c in chunks]), torch.cat([c.mask for c in chunks]), torch.cat([c.nf for c in chunks])
        )

    @torch.no_grad()
    def iter_results(
        self, source: FrameSource, prior: Prior, opts: InferenceOptions, generator: torch.Generator | None = None
    ) -> Iterator[ResultChunk]:
        """Run the pipeline on ``source``; yields :class:`ResultChunk` s in frame order."""
        T, H, W = source.count(), source.height, source.width
        h, w = opts.height or H, opts.width or W
        m = self.size_multiple
        if h % m or w % m:
            raise ValueError(f"processing size {h}x{w}: height and width must be multiples of {m} "
                             "(the models' total downsampling; see gcrafter.pipeline.processing_size)")
        if opts.decode_chunk_size < 1:
            raise ValueError(f"--decode-chunk-size must be >= 1, got {opts.decode_chunk_size}")
        if opts.prior_cache not in PRIOR_CACHES:
            raise ValueError(f"--prior-cache must be one of {', '.join(PRIOR_CACHES)}, got {opts.prior_cache!r}")
        if opts.lean:
            opts = replace(opts, low_memory=True)
        plan = plan_windows(T, opts.window_size, opts.overlap)
        whole = opts.whole_video if opts.whole_video is not None else len(plan.spans) == 1
        self.timer.reset()
        self.prior_nonfinite = 0
        self.max_buffered_frames = 0
        log.info("%d frames %dx%d, processing %dx%d, %d window(s) of %d (overlap %d), %s, %s", T, H, W, h, w,
                 len(plan.spans), plan.window, plan.overlap, self.variant, "one pass" if whole else "two passes")
        offload = [getattr(self, a) for a in LEAN_OFFLOADED] if opts.lean and self.device.type == "cuda" else []
        with StagingDir(opts.tmp_dir or tempfile.gettempdir(), "memmaps") as tmp:  # removed when killed too
            try:
                for m in offload:  # lean: on the device only while they run (see acceleration.resident)
                    m.to("cpu")
                if offload:
                    torch.cuda.empty_cache()
                lean_networks(self.unet, self.point_map_vae, opts.lean)
                run = _Run(self, source, prior, opts, plan, (h, w), whole, tmp)
                yield from run.results(generator)
            finally:
                lean_networks(self.unet, self.point_map_vae, False)
                for m in offload:
                    m.to(self.device)
        if self.prior_nonfinite:
            log.warning("prior: %d non-finite points were marked invalid", self.prior_nonfinite)


class _Run:
    """One inference run (state shared by the stages)."""

    def __init__(self, pipe: GeometryCrafterPipeline, source: FrameSource, prior: Prior, opts: InferenceOptions,
                 plan: WindowPlan, size: tuple[int, int], whole: bool, tmp: Path):
        self.p, self.source, self.prior, self.opts, self.plan = pipe, source, prior, opts, plan
        self.h, self.w = size
        self.H, self.W = source.height, source.width
        self.need_resize = (self.h, self.w) != (self.H, self.W)
        self.whole, self.tmp = whole, tmp
        self.C = opts.decode_chunk_size
        self.work = torch.device("cpu") if opts.low_memory else pipe.device  # priors and decoded maps live here
        self.timer = pipe.timer

    # -- prior -------------------------------------------------------------------------------------------

    def run_prior(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with self.timer.stage("prior"):
            n = frames.shape[0]
            points, mask = self.prior(frames.to(self.p.device, torch.float32))
            if tuple(points.shape) != (n, self.H, self.W, 3) or tuple(mask.shape) != (n, self.H, self.W):
                raise ValueError(f"prior returned points {tuple(points.shape)} and mask {tuple(mask.shape)} for "
                                 f"frames {tuple(frames.shape)}; expected [n, H, W, 3] and [n, H, W]")
            points, mask, bad = sanitize_prior(points.to(self.work, torch.float32), mask.to(self.work))
            self.p.prior_nonfinite += bad
        return points, mask

    def prior_cache_mode(self) -> str:
        """Where a streamed run keeps the first pass's prior: ``memory``, ``disk`` or nowhere (``recompute``)."""
        mode = self.opts.prior_cache
        if mode == "auto":
            nbytes = self.plan.num_frames * self.H * self.W * 13  # float32 points + bool mask
            mode = "memory" if nbytes <= PRIOR_MEMORY_BYTES else "recompute"
        return mode

    def prior_pass(self) -> tuple[PriorStats, Iterator]:
        """Statistics, and an iterator of ``(frames, points, mask)`` chunks for the second stage."""
        C, T = self.C, self.plan.num_frames
        bar = _bar(T, "prior", self.opts.progress)
        if self.whole:
            frames, pts, msk = [], [], []
            for chunk in self.source.chunks(C):
                p, m = self.run_prior(chunk)
                frames.append(chunk)
                pts.append(p)
                msk.append(m)
                bar.update(chunk.shape[0])
            bar.close()
            all_p, all_m = torch.cat(pts), torch.cat(msk)  # [T, H, W, 3], [T, H, W]
            stats = prior_stats_whole(all_p, all_m)
            sizes = [f.shape[0] for f in frames]
            bounds = np.cumsum([0] + sizes)
            it = ((f, all_p[a:b], all_m[a:b]) for f, a, b in zip(frames, bounds[:-1], bounds[1:]))
            return stats, it
        acc = PriorStatsAccumulator()
        cache, mode = None, self.prior_cache_mode()
        if mode == "disk":
            cache = (np.lib.format.open_memmap(self.tmp / "prior_points.npy", "w+", np.float32, (T, self.H, self.W, 3)),
                     np.lib.format.open_memmap(self.tmp / "prior_mask.npy", "w+", np.bool_, (T, self.H, self.W)))
        elif mode == "memory":
            cache = (np.empty((T, self.H, self.W, 3), np.float32), np.empty((T, self.H, self.W), np.bool_))
        start = 0
        for chunk in self.source.chunks(C):
            p, m = self.run_prior(chunk)
            acc.update(p, m)
            if cache is not None:
                cache[0][start : start + p.shape[0]] = p.cpu().numpy()
                cache[1][start : start + p.shape[0]] = m.cpu().numpy()
            start += chunk.shape[0]
            bar.update(chunk.shape[0])
        bar.close()
        if start != T:
            raise ValueError(f"{self.source.name}: read {start} frames, expected {T}")
        stats = acc.result()

        def second_pass():
            s = 0
            for chunk in self.source.chunks(C):
                n = chunk.shape[0]
                if cache is not None:
                    take = np.array if mode == "disk" else np.asarray  # copy out of the memory map only
                    p = torch.from_numpy(take(cache[0][s : s + n])).to(self.work)
                    m = torch.from_numpy(take(cache[1][s : s + n])).to(self.work)
                else:
                    p, m = self.run_prior(chunk)
                s += n
                yield chunk, p, m

        return stats, second_pass()

    # -- conditioning --------------------------------------------------------------------------------------

    def encode_chunk(self, frames: torch.Tensor, points: torch.Tensor, mask: torch.Tensor, stats: PriorStats):
        """One chunk -> ``(video latents [n, 4, h', w'], prior latents [n, 4, h', w'], CLIP embeddings [n, D])``."""
        p = self.p
        with self.timer.stage("prior"):
            maps = apply_prior_stats(points, mask, stats)
            if self.need_resize:
                maps = resize_prior_maps(maps, self.h, self.w)
        with self.timer.stage("encode"):
            f = frames.to(p.device, torch.float32)  # [n, 3, H, W]
            if self.need_resize:
                f = resize_video(f, self.h, self.w)
            video = f.to(p.dtype) * 2.0 - 1.0  # [n, 3, h, w] in [-1, 1]
            emb = p.clip(video)  # [n, D]
            per_frame = 1 if self.opts.lean else None  # the encoders are frame-local: same latents, less memory
            vlat = encode_video_latents(p.vae, video, per_frame).to(emb.dtype)  # [n, 4, h', w']
            plat = encode_point_map(
                p.point_map_vae, p.vae, maps.residual_input().to(p.device), maps.disparity.to(p.device), per_frame
            ).to(emb.dtype)  # [n, 4, h', w']
        if self.opts.low_memory:
            vlat, plat, emb = vlat.cpu(), plat.cpu(), emb.cpu()
        return vlat, plat, emb

    # -- UNet ----------------------------------------------------------------------------------------------

    def denoise(self, latents, vlat, plat, emb, ids, prev: torch.Tensor | None, overlap: int) -> torch.Tensor:
        """Released Euler loop of one window (``diff``); ``latents`` is the window's scaled initial noise."""
        p, sch, den = self.p, self.p.scheduler, self.p.denoiser
        cond = torch.cat([vlat, plat], dim=2)  # [1, n, 8, h', w']
        sch.set_timesteps(self.opts.num_inference_steps, device=p.device)
        for i, t in enumerate(sch.timesteps):
            if prev is not None and i == 0:
                latents[:, :overlap] = renoise_overlap(latents[:, :overlap], prev, sch.init_noise_sigma, sch.sigmas[i])
            latents = den.step(sch, latents, t, cond, emb, ids, self.opts.guidance_scale)
        return latents

    # -- decoding ------------------------------------------------------------------------------------------

    def decode(self, lat: torch.Tensor):
        """Stitched latents ``[n, 4, h', w']`` -> ``(nf [n, 2, H, W], log z [n, 1, H, W], valid [n, H, W])``."""
        p = self.p
        with self.timer.stage("decode"):
            z = (1 / p.scaling_factor) * lat.to(p.device, torch.float32)  # [n, 4, h', w']
            imap, log_z, mlogit = p.point_map_vae.decode(z, num_frames=z.shape[0])[:3]  # [n, 1, h, w] each
            imap, log_z, mlogit = imap.to(self.work), log_z.to(self.work), mlogit.to(self.work)
            if self.need_resize:
                imap, log_z, mlogit = resize_decoded(imap, log_z, mlogit, self.H, self.W, self.opts.use_extract_interp)
            nf = nf_maps(imap)  # [n, 2, H, W]
            valid = mlogit.squeeze(1) > 0  # [n, H, W]
        return nf, log_z, valid

    # -- the run -------------------------------------------------------------------------------------------

    def results(self, generator: torch.Generator | None) -> Iterator[ResultChunk]:
        p, opts, plan = self.p, self.opts, self.plan
        stats, chunk_iter = self.prior_pass()

        # conditioning (video latents, prior latents, CLIP embeddings) of the frames the windows still need
        buf = WindowBuffer(plan.window + self.C)
        enc_bar = _bar(plan.num_frames, "encode", opts.progress)

        def take(s: int, e: int):
            if buf.end < e:
                with resident(p.clip, p.device, opts.lean), resident(p.vae, p.device, opts.lean):
                    while buf.end < e:
                        frames, pts, msk = next(chunk_iter)
                        buf.append(*self.encode_chunk(frames, pts, msk, stats))
                        enc_bar.update(frames.shape[0])
                        p.max_buffered_frames = max(p.max_buffered_frames, len(buf))
            return [x.to(p.device) for x in buf.window(s, e)]  # [1, n, ...] views (copies with low_memory)

        ov, stride = plan.overlap, plan.stride
        noise = None
        ids = None
        stitcher = LatentStitcher(ov)
        decoder = _DecodeSink(self)
        unet_bar = tqdm(total=len(plan.spans), desc=f"unet ({p.variant})", unit="window", disable=not opts.progress,
                        leave=False, dynamic_ncols=True)
        for k, (s, e) in enumerate(plan.spans):
            vlat, plat, emb = take(s, e)
            with self.timer.stage("unet"), resident(p.unet, p.device, opts.lean):
                if ids is None:
                    ids = added_time_ids(1, p.unet, (7.0, 127.0, opts.noise_aug_strength), dtype=emb.dtype,
                                         device=p.device)  # [1, 3]
                if p.variant == "diff":
                    if noise is None:
                        p.scheduler.set_timesteps(opts.num_inference_steps, device=p.device)
                        shape = (1, plan.window, p.vae.config.latent_channels, self.h // p.vae_scale_factor,
                                 self.w // p.vae_scale_factor)
                        noise = randn_tensor(shape, generator=generator, device=p.device, dtype=emb.dtype)
                        noise = noise * p.scheduler.init_noise_sigma  # [1, window, 4, h', w']
                    window_noise = noise[:, : e - s].clone()
                    noise = rotate_noise(noise, ov, stride)
                    prev = stitcher.tail(ov).to(p.device) if k > 0 and ov > 0 else None
                    lat = self.denoise(window_noise, vlat, plat, emb, ids, prev, ov)
                else:
                    lat = p.denoiser.deterministic(plat, vlat, emb, ids)  # -F(cat[prior, video]; 1.6378)
            stitcher.add(lat.to(self.work))
            buf.release(plan.spans[k + 1][0] if k + 1 < len(plan.spans) else e)
            unet_bar.update(1)
            n_final = plan.final_before(k) - stitcher.emitted
            if n_final > 0:
                yield from decoder.push(stitcher.pop(n_final)[0])
        unet_bar.close()
        enc_bar.close()
        yield from decoder.flush()


class _DecodeSink:
    """Decodes final latents in chunks of ``decode_chunk_size`` from frame 0 and pools the focal."""

    def __init__(self, run: _Run):
        self.run = run
        self.C = run.C
        self.pending: torch.Tensor | None = None  # [n, 4, h', w'] latents not yet decoded
        self.next_frame = 0
        opts = run.opts
        self.fixed = opts.force_projection and opts.force_fixed_focal
        self.stored: list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]] = []  # whole + fixed focal
        self.focal = FocalAccumulator()
        self.mm = None  # streamed + fixed focal: log z and valid on disk until the focal is known
        self.bar = _bar(run.plan.num_frames, "decode", opts.progress)

    def push(self, lat: torch.Tensor) -> Iterator[ResultChunk]:
        self.pending = lat if self.pending is None else torch.cat([self.pending, lat])
        while self.pending is not None and self.pending.shape[0] >= self.C:
            chunk, self.pending = self.pending[: self.C], self.pending[self.C :]
            yield from self._decoded(chunk)

    def flush(self) -> Iterator[ResultChunk]:
        if self.pending is not None and self.pending.shape[0] > 0:
            yield from self._decoded(self.pending)
            self.pending = None
        self.bar.close()
        if not self.fixed:
            return
        if self.run.whole:
            nf_all = torch.cat([s[1] for s in self.stored])  # [T, 2, H, W]
            valid_all = torch.cat([s[3] for s in self.stored])  # [T, H, W]
            nf = pool_focal_fixed(nf_all, valid_all)  # [2]
            del nf_all
            for start, _, log_z, valid in self.stored:
                yield self._result(start, nf.to(log_z.device).expand(log_z.shape[0], 2), log_z, valid)
            self.stored = []
            return
        nf = self.focal.result()
        T = self.run.plan.num_frames
        lz_mm, v_mm = self.mm
        for a in range(0, T, self.C):
            b = min(a + self.C, T)
            log_z = torch.from_numpy(np.array(lz_mm[a:b]))[:, None]  # [n, 1, H, W]
            valid = torch.from_numpy(np.array(v_mm[a:b]))
            yield self._result(a, nf.expand(b - a, 2), log_z, valid)

    def _result(self, start: int, nf: torch.Tensor, log_z: torch.Tensor, valid: torch.Tensor) -> ResultChunk:
        points = points_from_nf(nf, log_z)  # [n, H, W, 3]
        return ResultChunk(start, points.cpu(), valid.cpu(), nf.float().cpu())

    def _decoded(self, lat: torch.Tensor) -> Iterator[ResultChunk]:
        run = self.run
        nf_map, log_z, valid = run.decode(lat)
        start = self.next_frame
        self.next_frame += lat.shape[0]
        self.bar.update(lat.shape[0])
        if not run.opts.force_projection:
            pooled = pool_focal_per_frame(nf_map, valid)  # [n, 2] (reported; the points use per-pixel maps)
            points = points_from_nf(nf_map, log_z)
            yield ResultChunk(start, points.cpu(), valid.cpu(), pooled.cpu())
        elif not self.fixed:
            yield self._result(start, pool_focal_per_frame(nf_map, valid), log_z, valid)
        elif run.whole:
            self.stored.append((start, nf_map, log_z, valid))
        else:
            self.focal.update(nf_map, valid)
            if self.mm is None:
                T, H, W = run.plan.num_frames, run.H, run.W
                self.mm = (np.lib.format.open_memmap(run.tmp / "log_z.npy", "w+", np.float32, (T, H, W)),
                           np.lib.format.open_memmap(run.tmp / "valid.npy", "w+", np.bool_, (T, H, W)))
            n = lat.shape[0]
            self.mm[0][start : start + n] = log_z[:, 0].cpu().numpy()
            self.mm[1][start : start + n] = valid.cpu().numpy()
