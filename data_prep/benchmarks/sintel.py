"""MPI Sintel (training split) as released by ``gen_sintel_video.py``.

Layout (``--root`` = the merged MPI-Sintel-complete + MPI-Sintel-depth-training folder)::

    training/clean/<seq>/frame_%04d.png       1024x436 RGB (``--sintel-pass final`` reads training/final/)
    training/depth/<seq>/frame_%04d.dpt       depth (.dpt, tag PIEH)
    training/camdata_left/<seq>/frame_%04d.cam  intrinsics M, extrinsics N
    training/{mask|invalid}/<seq>/frame_%04d.png  invalid-pixel masks (> 127 = invalid)

One clip per sequence with all its frames, sequences sorted by name, frames by number. Invalid pixels:
mask > 127 or depth < 1e-5. Intrinsics per frame from the ``.cam`` (fx = M00, fy = M11, cx = M02,
cy = M12). Centre crop 436x872 (left offset 76).

The invalid-mask folder: the released script reads ``training/mask/``, which no official package has; the
complete package ships ``training/invalid/``. ``--sintel-mask auto`` (default) uses ``mask/`` when it
exists and ``invalid/`` otherwise; ``mask``/``invalid`` force one, ``none`` uses depth validity only.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
from PIL import Image

from data_prep.readers.base import CorruptFrame, LayoutError

from .common import BenchmarkBuilder, Clip, GTFrame, even_trim, fill_invalid
from .formats import read_cam, read_dpt, read_rgb

log = logging.getLogger("data_prep.benchmark")

MASK_CHOICES = ("auto", "mask", "invalid", "none")


def _frame_number(path: Path) -> int:
    return int(path.name.split("_")[-1][:-4])


class Sintel(BenchmarkBuilder):
    name = "sintel"
    layout = "training/{clean,depth,camdata_left,mask|invalid}/<seq>/frame_NNNN.{png,dpt,cam,png}"
    crop = (436, 872)
    video_quality = 9

    def __init__(self, root, mask: str = "auto", rgb_pass: str = "clean", **options) -> None:
        if mask not in MASK_CHOICES:
            raise ValueError(f"--sintel-mask {mask!r}: expected one of {', '.join(MASK_CHOICES)}")
        super().__init__(root, mask=mask, rgb_pass=rgb_pass, **options)
        self.split = self.root / "training"
        self.rgb_dir = self.split / rgb_pass
        self.mask_dir = self._mask_dir(mask)

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("sintel")
        g.add_argument("--sintel-mask", choices=MASK_CHOICES, default="auto",
                       help="invalid-mask folder: auto = training/mask/ if present else training/invalid/")
        g.add_argument("--sintel-pass", choices=("clean", "final"), default="clean",
                       help="rendering pass for the RGB video (released: clean)")

    @classmethod
    def options_from_args(cls, args: argparse.Namespace) -> dict:
        return {"mask": args.sintel_mask, "rgb_pass": args.sintel_pass}

    def _mask_dir(self, mask: str) -> Path | None:
        if mask == "none":
            return None
        if mask == "auto":
            for folder in ("mask", "invalid"):
                if (self.split / folder).is_dir():
                    return self.split / folder
            raise LayoutError(
                f"sintel: neither {self.split / 'mask'} nor {self.split / 'invalid'} exists "
                "(pass --sintel-mask none to use depth validity only)"
            )
        return self.split / mask

    def describe(self) -> dict:
        return super().describe() | {"mask_dir": str(self.mask_dir) if self.mask_dir else None}

    def check_layout(self) -> None:
        paths = [self.rgb_dir, self.split / "depth", self.split / "camdata_left"]
        self.require(*paths, *([self.mask_dir] if self.mask_dir else []))
        log.info("sintel: invalid masks from %s", self.mask_dir or "depth only")

    def clips(self) -> list[Clip]:
        out = []
        for seq in sorted(p.name for p in self.rgb_dir.iterdir() if p.is_dir()):
            frames = sorted((self.rgb_dir / seq).glob("frame_*.png"), key=_frame_number)
            if frames:
                out.append(Clip(seq, [f.name for f in frames]))
        return out

    def load_frame(self, clip: Clip, item: str) -> GTFrame:
        stem = item[:-4]
        rgb = read_rgb(self.rgb_dir / clip.seq / item)
        depth = read_dpt(self.split / "depth" / clip.seq / f"{stem}.dpt")
        invalid = depth < 1e-5
        if self.mask_dir is not None:
            mask_path = self.mask_dir / clip.seq / item
            try:
                with Image.open(mask_path) as im:
                    m = np.array(im).astype(np.uint8) > 127
            except OSError as e:
                raise CorruptFrame(f"{mask_path}: cannot read the invalid mask ({e})") from e
            if m.ndim == 3:
                m = m[..., 0]
            if m.shape != depth.shape:
                raise CorruptFrame(f"{mask_path}: mask {m.shape} does not match depth {depth.shape}")
            invalid = invalid | m
        if rgb.shape[:2] != depth.shape:
            raise CorruptFrame(f"{self.rgb_dir / clip.seq / item}: RGB {rgb.shape[:2]} does not match depth {depth.shape}")
        M, _ = read_cam(self.split / "camdata_left" / clip.seq / f"{stem}.cam")
        depth, disp, valid = fill_invalid(depth, invalid)
        K = (float(M[0, 0]), float(M[1, 1]), float(M[0, 2]), float(M[1, 2]))
        return even_trim(GTFrame(rgb, depth, disp, valid, K, source=str(self.rgb_dir / clip.seq / item)))


BUILDER = Sintel
