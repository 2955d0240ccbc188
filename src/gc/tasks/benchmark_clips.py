"""Benchmark clips in the batch contract, for validation during training (:mod:`.benchmark_validation`).

A clip of the released evaluation layout (``<root>/<NAME>/filename_list.txt``, an mp4 and an HDF5 per clip,
see :mod:`gcrafter.eval.gt`) becomes one :class:`BenchClip`:

- the first ``frames`` frames of the mp4 (RGB) and of the HDF5 (``point_map``, ``valid_mask``);
- per-frame intrinsics recovered by least squares from the GT point map (the layout stores no ``K``; the
  point map was unprojected with integer pixel coordinates, so the fit gives ``K`` of the stored frames);
- cover-resized and centre-cropped to ``size`` (:func:`gcrafter.data.resample.zoom_crop`): RGB with the area
  filter when shrinking (bilinear otherwise), depth, mask and GT points with the nearest input pixel, ``K``
  exactly;
- ``batch`` in the contract of :mod:`gcrafter.data.targets` (``B = 1``): ``rgb`` uint8 ``[1, T, 3, h, w]``,
  ``depth`` float32 ``[1, T, h, w]`` divided by the clip's mean valid z (0 = invalid), ``mask`` bool
  ``[1, T, h, w]``, ``K`` float32 ``[1, T, 4]``, ``key = ["<NAME>/<seq>/<st>_<ed>"]``;
- ``gt``: the resized GT (:class:`gcrafter.eval.GTClip`, metres as stored) the protocol scores against.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gcrafter.data.resample import crop_intrinsics_np, nearest_indices, resample_rgb, zoom_crop
from gcrafter.eval.gt import ClipEntry, GTClip, load_gt, read_filename_list
from gcrafter.eval.protocol import MAX_DEPTH
from gcrafter.geometry import CoverCrop, clip_scale
from gcrafter.media.frames import read_frames
from gcrafter.poses.intrinsics import estimate_intrinsics

__all__ = [
    "CONFIG_KEY", "BenchClip", "BenchmarkConfigError", "check_benchmark_root", "check_names", "check_size",
    "load_benchmark", "load_clip", "output_crop", "recover_intrinsics",
]

log = logging.getLogger(__name__)

CONFIG_KEY = "callbacks.benchmark_val"  # where the settings live in the training config (named in errors)
LIST_NAME = "filename_list.txt"
BUILD_HINT = "build it with `python -m data_prep benchmark NAME --root RAW --out BENCH` and pass paths.bench_dir=BENCH"


class BenchmarkConfigError(ValueError):
    """A setting of ``callbacks.benchmark_val`` cannot work; the message names the key and what was expected."""


@dataclass
class BenchClip:
    """One benchmark clip ready for a task: ``batch`` (the batch contract, CPU) and ``gt`` at the same size."""

    name: str  # benchmark NAME (sets the protocol: alignment weighting, depth cap)
    key: str  # "<NAME>/<seq>/<st>_<ed>"
    batch: dict
    gt: GTClip

    @property
    def frames(self) -> int:
        return int(self.gt.valid_mask.shape[0])


def check_size(size) -> tuple[int, int] | None:
    """``size`` as ``(h, w)`` (positive multiples of 64) or None; :class:`BenchmarkConfigError` otherwise."""
    if size is None:
        return None
    out = tuple(int(s) for s in size)
    if len(out) != 2 or any(s <= 0 or s % 64 for s in out):
        raise BenchmarkConfigError(f"{CONFIG_KEY}.size must be null or [H, W], positive multiples of 64, got {list(size)}")
    return out


def check_benchmark_root(root: str | Path | None, names: list[str]) -> Path:
    """Raise naming ``callbacks.benchmark_val.root`` / ``.names`` unless every ``root/NAME/filename_list.txt`` exists."""
    if root is None or not Path(root).is_dir():
        raise FileNotFoundError(f"{CONFIG_KEY}.root={root}: no such folder; expected a benchmark folder BENCH holding "
                                f"NAME/{LIST_NAME} ({BUILD_HINT})")
    for name in names:
        path = Path(root) / name / LIST_NAME
        if not path.is_file():
            raise FileNotFoundError(f"{CONFIG_KEY}.names: benchmark {name!r} not found: expected {path} ({BUILD_HINT})")
    return Path(root)


def check_names(names) -> list[str]:
    """Benchmark NAMEs as strings; :class:`BenchmarkConfigError` naming ``.names`` for an empty or unknown one."""
    out = [str(n) for n in ([names] if isinstance(names, str) else list(names or []))]
    if not out:
        raise BenchmarkConfigError(f"{CONFIG_KEY}.names is empty: list benchmark NAMEs, e.g. [sintel]")
    unknown = [n for n in out if n not in MAX_DEPTH]
    if unknown:
        raise BenchmarkConfigError(f"{CONFIG_KEY}.names: unknown benchmark {unknown[0]!r} (the protocol knows "
                                   f"{', '.join(sorted(MAX_DEPTH))})")
    return out


def recover_intrinsics(point_map: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``K [T, 4]`` float64 ``(fx, fy, cx, cy)`` of the stored frames, fitted per frame from ``point_map [T, H, W, 3]``
    over ``mask [T, H, W]``; one fit over the clip when a frame has too few valid pixels."""
    try:
        return estimate_intrinsics(point_map, mask, shared=False)  # [T, 4]
    except ValueError:
        log.info("val_bench: a frame has too few valid GT points for its own intrinsics; fitting one K per clip")
        return estimate_intrinsics(point_map, mask, shared=True)  # [T, 4]; raises when the clip has too few


def output_crop(height: int, width: int, size: tuple[int, int] | None, where: str) -> CoverCrop:
    """Cover-resize + centre crop of ``height x width`` to ``size`` (None: keep, which must be multiples of 64)."""
    if size is None:
        if height % 64 or width % 64:
            raise BenchmarkConfigError(
                f"{CONFIG_KEY}.size=null keeps the clips' size, but {where} is {height}x{width} (the models need "
                "multiples of 64): set callbacks.benchmark_val.size=[H,W], e.g. [320,640] (the training resolution)"
            )
        return zoom_crop(height, width, height, width)
    return zoom_crop(height, width, *size)


def _read_rgb(path: Path, frames: int) -> np.ndarray:
    """The first ``frames`` frames of an mp4 as uint8 ``[T, H, W, 3]``."""
    rgb = read_frames(path, process_length=frames)  # [T, H, W, 3] uint8
    if rgb.shape[0] < frames:
        raise ValueError(f"{path}: {rgb.shape[0]} frames decoded, the ground truth has {frames}")
    return rgb


def load_clip(gt_dir: str | Path, entry: ClipEntry, name: str, frames: int, size: tuple[int, int] | None) -> BenchClip:
    """One clip of ``gt_dir`` as a :class:`BenchClip` (see the module docstring); raises naming the file at fault."""
    gt_dir = Path(gt_dir)
    gt = load_gt(gt_dir / entry.data, frames=frames)
    T, H, W = gt.shape
    rgb = _read_rgb(gt_dir / entry.video, T)  # [T, H, W, 3]
    if rgb.shape[1:3] != (H, W):
        raise ValueError(f"{gt_dir / entry.video}: frames are {rgb.shape[2]}x{rgb.shape[1]}, the ground truth "
                         f"{entry.data} is {W}x{H}")
    crop = output_crop(H, W, size, str(gt_dir / entry.video))
    K = recover_intrinsics(gt.point_map, gt.valid_mask).numpy()  # [T, 4] float64, stored frames
    K_out = torch.from_numpy(crop_intrinsics_np(K, crop).astype(np.float32))  # [T, 4], output frames
    rows, cols = (torch.from_numpy(i) for i in nearest_indices(crop))  # [h], [w]
    points = gt.point_map[:, rows[:, None], cols[None, :]].contiguous()  # [T, h, w, 3]
    z = points[..., 2]  # [T, h, w]
    valid = gt.valid_mask[:, rows[:, None], cols[None, :]] & torch.isfinite(points).all(-1) & (z > 0)  # [T, h, w]
    if not bool(valid.any()):
        raise ValueError(f"{gt_dir / entry.data}: no valid ground-truth pixel in the first {T} frames")
    depth = torch.where(valid, z / clip_scale(z, valid), torch.zeros_like(z)).float()  # [T, h, w], mean valid z = 1
    rgb_out = np.stack([resample_rgb(frame, crop) for frame in rgb])  # [T, h, w, 3]
    key = f"{name}/{entry.video.removesuffix('.mp4').removesuffix('_rgb')}"
    batch = {
        "rgb": torch.from_numpy(rgb_out).permute(0, 3, 1, 2).contiguous()[None],  # [1, T, 3, h, w] uint8
        "depth": depth[None],  # [1, T, h, w] float32
        "mask": valid[None],  # [1, T, h, w] bool
        "K": K_out[None],  # [1, T, 4] float32
        "key": [key],
    }
    return BenchClip(name, key, batch, GTClip(points, valid))


def load_benchmark(root: str | Path, name: str, clips: int, frames: int, size: tuple[int, int] | None
                   ) -> tuple[list[BenchClip], dict[str, str]]:
    """The first ``clips`` clips of ``root/name``; a broken clip is logged and returned in ``skipped`` (key -> reason).

    A setting that cannot work for any clip (:class:`BenchmarkConfigError`) is raised instead.
    """
    gt_dir = Path(root) / name
    loaded, skipped = [], {}
    for entry in read_filename_list(gt_dir)[:clips]:
        try:
            loaded.append(load_clip(gt_dir, entry, name, frames, size))
        except BenchmarkConfigError:
            raise
        except Exception as e:  # a broken clip never stops a long run: logged, counted, skipped
            reason = str(e) if isinstance(e, (OSError, ValueError)) else f"{type(e).__name__}: {e}"
            log.warning("val_bench: skipped clip %s/%s: %s", name, entry.video, reason)
            skipped[f"{name}/{entry.video}"] = reason
    return loaded, skipped
