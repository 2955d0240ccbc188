"""Per-stage wall time and work of one inference call, measured on the networks both pipelines share.

Forward hooks on the shared modules time each call (with a CUDA synchronisation at both ends) and count the
frames it processed, so our pipeline and the released restatement are measured by the very same probes:

| stage    | what is timed                               | work counted                                   |
|----------|---------------------------------------------|------------------------------------------------|
| io       | pulling frames from the frame source        | -                                              |
| prior    | the prior callable                          | frames through the prior network               |
| encode   | SVD VAE encoder, point-map residual encoder | SVD-encoder frames (video + disparity), residual-encoder frames |
| clip     | CLIP vision tower                           | frames embedded                                |
| unet     | the UNet                                    | frame-passes (batch x frames, every call)      |
| stitch   | the window blend and append                 | -                                              |
| decode   | point-map VAE decoder                       | frames decoded                                 |

``io`` and ``stitch`` wrap a method or an iterator (:meth:`StageProbe.wrap_method`,
:meth:`StageProbe.wrap_iterator`); the rest are module hooks. Everything else a call spends (prior
post-processing, resizes, CLIP pre-processing, focal pooling and point recovery, host copies) is the call's wall
time minus these stages.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator

import torch

__all__ = ["STAGES", "StageProbe", "minimum_work"]

STAGES = ("io", "prior", "encode", "clip", "unet", "stitch", "decode")


def _frames(stage: str, module: torch.nn.Module, args: tuple, kwargs: dict) -> int:
    x = args[0] if args else next(iter(kwargs.values()))
    if stage == "unet":
        return int(x.shape[0] * x.shape[1])  # sample [B, T, C, h, w]
    return int(x.shape[0])  # [N, C, H, W]


class StageProbe:
    """Hooks on ``{stage: [module, ...]}``; ``wrap_prior`` times and counts the prior callable."""

    def __init__(self, modules: dict[str, list[torch.nn.Module]], device: torch.device):
        self.device = torch.device(device)
        self.seconds: dict[str, float] = defaultdict(float)
        self.work: dict[str, int] = defaultdict(int)
        self._t0: dict[int, float] = {}
        self._handles = []
        self._patched: list[tuple[object, str, object]] = []  # (owner, name, what its own __dict__ held)
        for stage, mods in modules.items():
            for i, m in enumerate(mods):
                key = f"{stage}:{i}" if stage == "encode" else stage
                self._handles.append(m.register_forward_pre_hook(self._pre(key, stage), with_kwargs=True))
                self._handles.append(m.register_forward_hook(self._post(stage), with_kwargs=True))

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _pre(self, key: str, stage: str):
        def hook(module, args, kwargs):
            self._sync()
            self.work[f"{key}_frames" if stage == "encode" else f"{stage}_frames"] += _frames(stage, module, args, kwargs)
            self._t0[id(module)] = time.perf_counter()
        return hook

    def _post(self, stage: str):
        def hook(module, args, kwargs, output):
            self._sync()
            self.seconds[stage] += time.perf_counter() - self._t0.pop(id(module))
        return hook

    def _timed(self, stage: str, fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            self._sync()
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            self._sync()
            self.seconds[stage] += time.perf_counter() - t0
            return out
        return timed

    def wrap_prior(self, prior: Callable) -> Callable:
        """``prior`` timed as ``prior``, counting the frames it is given."""
        timed = self._timed("prior", prior)

        def counted(frames: torch.Tensor):
            self.work["prior_frames"] += int(frames.shape[0])
            return timed(frames)
        return counted

    def wrap_method(self, owner: object, name: str, stage: str) -> None:
        """Time every call of ``owner.name`` (a class's method or one instance's) as ``stage``."""
        self._patched.append((owner, name, vars(owner).get(name)))
        setattr(owner, name, self._timed(stage, getattr(owner, name)))

    def wrap_iterator(self, owner: object, name: str, stage: str) -> None:
        """Time each item that the iterator returned by ``owner.name(...)`` yields, as ``stage``."""
        make = getattr(owner, name)

        step = self._timed(stage, next)

        def timed_iter(*args, **kwargs) -> Iterator:
            it = iter(make(*args, **kwargs))
            while True:
                try:
                    item = step(it)
                except StopIteration:
                    return
                yield item

        self._patched.append((owner, name, vars(owner).get(name)))
        setattr(owner, name, timed_iter)

    def reset(self) -> None:
        self.seconds.clear()
        self.work.clear()

    def remove(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []
        for owner, name, own in reversed(self._patched):
            if own is None:
                delattr(owner, name)
            else:
                setattr(owner, name, own)
        self._patched = []

    def snapshot(self, wall: float) -> dict:
        """``{"seconds": {stage: s, ..., "other": s}, "work": {...}}`` of the calls since the last reset."""
        sec = {s: round(self.seconds.get(s, 0.0), 6) for s in STAGES}
        sec["other"] = round(max(wall - sum(sec.values()), 0.0), 6)
        work = {
            "prior_frames": self.work.get("prior_frames", 0),
            "svd_encoder_frames": self.work.get("encode:0_frames", 0),
            "residual_encoder_frames": self.work.get("encode:1_frames", 0),
            "clip_frames": self.work.get("clip_frames", 0),
            "unet_frame_passes": self.work.get("unet_frames", 0),
            "decoded_frames": self.work.get("decode_frames", 0),
        }
        return {"seconds": sec, "work": work}


def minimum_work(spans: list[tuple[int, int]], num_frames: int, variant: str, steps: int, guidance: float) -> dict:
    """The work the algorithm needs: every frame through each network once, and the UNet over each window
    (one pass for ``determ``, ``steps`` for ``diff``, twice as many with classifier-free guidance)."""
    passes = 1 if variant == "determ" else steps * (2 if guidance > 1.0 else 1)
    return {
        "prior_frames": num_frames, "svd_encoder_frames": 2 * num_frames, "residual_encoder_frames": num_frames,
        "clip_frames": num_frames, "unet_frame_passes": passes * sum(e - s for s, e in spans),
        "decoded_frames": num_frames,
    }
