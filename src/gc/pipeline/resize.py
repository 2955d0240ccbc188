"""Resolution handling: the processing size (multiples of 64), the input downsample ratio, resizes.

The UNet and both VAEs need a processing size in multiples of their total downsampling, 64 for the released
models (``GeometryCrafterPipeline.size_multiple``). The released ``run.py`` asserts it; here a size that is not
a multiple is rounded to the nearest one (at least one multiple) and the change is logged. The frames
are resized to the processing size inside the pipeline (bicubic + antialias) and the results come back at the
pipeline's input size. ``downsample_ratio > 1`` (released ``run.py``, used for DDAD) first shrinks the frames
(bicubic + antialias, ``round(H / r) x round(W / r)``) and upsamples the point maps bilinearly at the end,
with the mask thresholded at 0.5.
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F

__all__ = [
    "MULTIPLE",
    "downsample_frames",
    "downsampled_size",
    "processing_size",
    "resize_video",
    "round_to_multiple",
    "upsample_results",
]

log = logging.getLogger(__name__)

MULTIPLE = 64  # the released models' total downsampling (VAE x8, UNet x8)


def round_to_multiple(x: float, multiple: int = MULTIPLE) -> int:
    """Nearest multiple of ``multiple`` (at least ``multiple``)."""
    return max(multiple, int(round(x / multiple)) * multiple)


def processing_size(
    in_height: int,
    in_width: int,
    height: int | None = None,
    width: int | None = None,
    max_res: int | None = None,
    multiple: int = MULTIPLE,
) -> tuple[int, int]:
    """Processing ``(height, width)`` for frames of ``in_height x in_width``.

    ``height`` and ``width`` (both or neither) win; else ``max_res`` scales the longer side down to at most
    ``max_res`` (never up); else the input size. The result is rounded to multiples of ``multiple`` with a
    logged message when that changes it.
    """
    if (height is None) != (width is None):
        raise ValueError(f"--height and --width go together, got height={height}, width={width}")
    if height is not None and max_res is not None:
        raise ValueError("give either --height/--width or --max-res, not both")
    if height is not None:
        if height <= 0 or width <= 0:
            raise ValueError(f"--height/--width must be positive, got {height}x{width}")
        h, w = float(height), float(width)
        what = f"requested {height}x{width}"
    elif max_res is not None:
        if max_res < multiple:
            raise ValueError(f"--max-res must be >= {multiple}, got {max_res}")
        scale = min(1.0, max_res / max(in_height, in_width))
        h, w = in_height * scale, in_width * scale
        what = f"input {in_height}x{in_width} scaled to --max-res {max_res} ({h:.1f}x{w:.1f})"
    else:
        h, w = float(in_height), float(in_width)
        what = f"input {in_height}x{in_width}"
    out = (round_to_multiple(h, multiple), round_to_multiple(w, multiple))
    if out != (h, w):
        log.info("Processing size %dx%d (%s, rounded to multiples of %d)", out[0], out[1], what, multiple)
    return out


def resize_video(frames: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Released frame resize: bicubic, antialias, ``align_corners=False``, clamped to [0, 1]. ``[n, 3, H, W]``."""
    return F.interpolate(frames, (height, width), mode="bicubic", align_corners=False, antialias=True).clamp(0, 1)


def downsampled_size(height: int, width: int, ratio: float) -> tuple[int, int]:
    """``(round(H / r), round(W / r))`` for ``ratio > 1``, else the input size."""
    if ratio <= 0:
        raise ValueError(f"--downsample-ratio must be > 0, got {ratio}")
    if ratio <= 1.0:
        return height, width
    return round(height / ratio), round(width / ratio)


def downsample_frames(frames: torch.Tensor, ratio: float) -> torch.Tensor:
    """Released ``run.py`` input downsample (bicubic + antialias, clamped) for ``ratio > 1``. ``[n, 3, H, W]``."""
    if ratio <= 1.0:
        return frames
    h, w = downsampled_size(frames.shape[-2], frames.shape[-1], ratio)
    return F.interpolate(frames, (h, w), mode="bicubic", antialias=True).clamp(0, 1)


def upsample_results(
    points: torch.Tensor, mask: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Released ``run.py`` output upsample: points ``[n, h, w, 3]`` bilinear, mask ``[n, h, w]`` bilinear > 0.5."""
    if points.shape[1:3] == (height, width):
        return points, mask
    pts = F.interpolate(points.permute(0, 3, 1, 2), (height, width), mode="bilinear").permute(0, 2, 3, 1)
    msk = F.interpolate(mask.float().unsqueeze(1), (height, width), mode="bilinear").squeeze(1) > 0.5
    return pts, msk
