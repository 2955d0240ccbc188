"""DIODE validation split (indoors + outdoor), one single-frame clip per image.

Layout (diode-devkit)::

    val/{indoors,outdoor}/scene_<s>/scan_<c>/<id>.png             1024x768 RGB
    val/{indoors,outdoor}/scene_<s>/scan_<c>/<id>_depth.npy       float32 metres, [768, 1024, 1] (squeezed)
    val/{indoors,outdoor}/scene_<s>/scan_<c>/<id>_depth_mask.npy  [768, 1024], 1 = valid return

The release has no DIODE script; this builder applies the shared conventions. Intrinsics are DIODE's
published ``fx, fy, cx, cy = 886.81, 927.06, 512, 384`` (fx != fy is intentional). Valid pixels:
mask > 0 and depth >= 1e-5, then refined by a Canny edge filter (paper: "we employ a Canny filter to detect
edge regions, subsequently refining the valid masks") whose exact settings are unpublished, so the
defaults below are **our choice**, all configurable:

- ``--diode-canny log_depth`` (default): Canny on the gradient of log-depth, computed with 3x3 Sobel /
  8 (so a ramp reads its slope per pixel and a depth step of ratio r reads about ``ln(r) / 2``); invalid
  pixels do not contribute (filled from valid neighbours, zero gradient inside holes). Thresholds are in
  those log-depth units, default low 0.05 / high 0.1 (steps of about 10% / 20% in depth), L2 gradient.
- ``--diode-canny rgb``: OpenCV Canny on the grey image, 8-bit thresholds (default 100 / 200).
- ``--diode-canny off``: no refinement.
- ``--diode-canny-dilate R`` (default 1): edges are dilated by a (2R+1)^2 square before removal.

Clips are ``val/<indoors|outdoor>/<scene>/<scan>/<id>/00000_00001_*``; no crop.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from data_prep.readers.base import CorruptFrame

from .common import BenchmarkBuilder, Clip, GTFrame, fill_invalid
from .formats import read_rgb

INTRINSICS = (886.81, 927.06, 512.0, 384.0)
SPLITS = ("indoors", "outdoor")
CANNY_SOURCES = ("log_depth", "rgb", "off")
_DEFAULT_THRESHOLDS = {"log_depth": (0.05, 0.1), "rgb": (100.0, 200.0), "off": (0.0, 0.0)}
_Q = 1000.0  # fixed-point scale of the int16 log-depth gradients handed to cv2.Canny


@dataclass(frozen=True)
class CannyEdgeFilter:
    """Edge pixels to drop from a depth mask; see the module docstring for the units of ``low``/``high``."""

    source: str = "log_depth"
    low: float | None = None
    high: float | None = None
    dilate: int = 1

    def __post_init__(self) -> None:
        if self.source not in CANNY_SOURCES:
            raise ValueError(f"--diode-canny {self.source!r}: expected one of {', '.join(CANNY_SOURCES)}")
        lo, hi = _DEFAULT_THRESHOLDS[self.source]
        object.__setattr__(self, "low", lo if self.low is None else float(self.low))
        object.__setattr__(self, "high", hi if self.high is None else float(self.high))
        if self.dilate < 0:
            raise ValueError(f"--diode-canny-dilate must be >= 0, got {self.dilate}")

    def edges(self, rgb: np.ndarray, depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Bool ``[H, W]``: dilated edge pixels (all False when ``source == "off"``)."""
        if self.source == "off":
            return np.zeros(depth.shape, dtype=bool)
        if self.source == "rgb":
            grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            e = cv2.Canny(grey, self.low, self.high, L2gradient=True) > 0
        else:
            e = self._log_depth_edges(depth, valid)
        if self.dilate > 0:
            k = np.ones((2 * self.dilate + 1, 2 * self.dilate + 1), np.uint8)
            e = cv2.dilate(e.astype(np.uint8), k) > 0
        return e

    def _log_depth_edges(self, depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
        logz = np.where(valid, np.log(np.maximum(depth, 1e-6)), 0.0).astype(np.float32)  # [H, W]
        v = valid.astype(np.float32)
        num = cv2.boxFilter(logz, -1, (3, 3), normalize=False, borderType=cv2.BORDER_REPLICATE)
        den = cv2.boxFilter(v, -1, (3, 3), normalize=False, borderType=cv2.BORDER_REPLICATE)
        filled = np.where(valid, logz, np.where(den > 0, num / np.maximum(den, 1.0), 0.0)).astype(np.float32)
        grads = []
        for dx, dy in ((1, 0), (0, 1)):
            g = cv2.Sobel(filled, cv2.CV_32F, dx, dy, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
            g[~valid] = 0.0
            grads.append(np.clip(np.round(g * _Q), -32767, 32767).astype(np.int16))
        return cv2.Canny(grads[0], grads[1], self.low * _Q, self.high * _Q, L2gradient=True) > 0


class Diode(BenchmarkBuilder):
    name = "diode"
    layout = "val/{indoors,outdoor}/scene_*/scan_*/<id>{.png,_depth.npy,_depth_mask.npy}"
    crop = None
    video_quality = 9

    def __init__(self, root, canny: CannyEdgeFilter | None = None, splits: tuple[str, ...] = SPLITS, **options) -> None:
        canny = canny or CannyEdgeFilter()
        super().__init__(root, canny=asdict(canny), splits=list(splits), **options)
        self.canny = canny
        self.splits = tuple(splits)

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("diode")
        g.add_argument("--diode-splits", default="indoors,outdoor", help="comma-separated: indoors,outdoor")
        g.add_argument("--diode-canny", choices=CANNY_SOURCES, default="log_depth", help="edge detector input")
        g.add_argument("--diode-canny-low", type=float, default=None,
                       help="low hysteresis threshold (log_depth: 0.05; rgb: 100)")
        g.add_argument("--diode-canny-high", type=float, default=None,
                       help="high hysteresis threshold (log_depth: 0.1; rgb: 200)")
        g.add_argument("--diode-canny-dilate", type=int, default=1, help="edge dilation radius in pixels")

    @classmethod
    def options_from_args(cls, args: argparse.Namespace) -> dict:
        splits = tuple(s for s in args.diode_splits.split(",") if s)
        bad = [s for s in splits if s not in SPLITS]
        if bad:
            raise ValueError(f"--diode-splits: unknown {bad}; expected a subset of {','.join(SPLITS)}")
        canny = CannyEdgeFilter(args.diode_canny, args.diode_canny_low, args.diode_canny_high, args.diode_canny_dilate)
        return {"canny": canny, "splits": splits}

    def check_layout(self) -> None:
        self.require(*(self.root / "val" / s for s in self.splits))

    def clips(self) -> list[Clip]:
        out = []
        for split in self.splits:
            for rgb in sorted((self.root / "val" / split).glob("scene_*/scan_*/*.png")):
                rel = rgb.parent.relative_to(self.root)
                out.append(Clip(f"{rel.as_posix()}/{rgb.stem}", [rgb.stem]))
        return out

    def load_frame(self, clip: Clip, item: str) -> GTFrame:
        folder = self.root / clip.seq.rsplit("/", 1)[0]
        rgb = read_rgb(folder / f"{item}.png")
        depth_path, mask_path = folder / f"{item}_depth.npy", folder / f"{item}_depth_mask.npy"
        try:
            depth = np.load(depth_path).squeeze().astype(np.float32)
            mask = np.load(mask_path).squeeze() > 0
        except (OSError, ValueError) as e:
            raise CorruptFrame(f"{depth_path} / {mask_path}: cannot load ({e})") from e
        if depth.shape != rgb.shape[:2] or mask.shape != depth.shape:
            raise CorruptFrame(f"{depth_path}: depth {depth.shape}, mask {mask.shape} and RGB {rgb.shape[:2]} differ")
        valid = mask & (depth >= 1e-5) & np.isfinite(depth)
        valid &= ~self.canny.edges(rgb, depth, valid)
        depth, disp, valid = fill_invalid(depth, ~valid)
        return GTFrame(rgb, depth, disp, valid, INTRINSICS, source=str(depth_path))


BUILDER = Diode
