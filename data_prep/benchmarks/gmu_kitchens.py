"""GMU Kitchens as released by ``gen_gmu_kitchen_video.py``.

Layout::

    gmu_scene<k>/Images/rgb_<n>.png     1920x1080 RGB
    gmu_scene<k>/Depths/depth_<n>.png   uint16 millimetres

Every ``gmu_scene*`` folder (sorted), frames sorted by ``int(n)`` and taken ``[:220:2]`` (110 frames).
Depth = png / 1000, invalid < 1e-5 (filled with 1e-5, disparity 0), then everything is resized to
960x540: RGB with ``INTER_CUBIC``, depth and disparity with ``INTER_LINEAR`` (so the 1e-5 fill blends in
at hole borders, as released) and the mask linearly, thresholded at > 0.5. The fixed full-resolution
intrinsics fx, fy = 1048, 1051 and cx, cy = 960, 529 are halved. No centre crop.
"""

from __future__ import annotations

import cv2
import numpy as np

from data_prep.readers.base import CorruptFrame, LayoutError

from .common import BenchmarkBuilder, Clip, GTFrame, fill_invalid
from .formats import read_mm_depth, read_rgb

STRIDE = 2
MAX_FRAMES = 110 * STRIDE
FOCAL = (1048.0, 1051.0)
PRINCIPAL_POINT = (960.0, 529.0)
SIZE = (960, 540)  # (width, height) after the resize


def _frame_number(name: str) -> int:
    return int(name[4:-4])  # rgb_<n>.png


class GMUKitchens(BenchmarkBuilder):
    name = "gmu_kitchens"
    layout = "gmu_scene*/{Images/rgb_<n>.png, Depths/depth_<n>.png}"
    crop = None
    video_quality = 10

    def check_layout(self) -> None:
        self.require(self.root)
        if not any(p.name.startswith("gmu_scene") and p.is_dir() for p in self.root.iterdir()):
            raise LayoutError(f"gmu_kitchens: expected layout {self.layout!r}: no gmu_scene* folder in {self.root}")

    def clips(self) -> list[Clip]:
        out = []
        for scene in sorted(p.name for p in self.root.iterdir() if p.name.startswith("gmu_scene") and p.is_dir()):
            names = sorted((p.name for p in (self.root / scene / "Images").glob("rgb_*.png")), key=_frame_number)
            if names:
                out.append(Clip(scene, names[:MAX_FRAMES:STRIDE]))
        return out

    def load_frame(self, clip: Clip, item: str) -> GTFrame:
        rgb_path = self.root / clip.seq / "Images" / item
        depth_path = self.root / clip.seq / "Depths" / item.replace("rgb_", "depth_")
        rgb = read_rgb(rgb_path)
        depth = read_mm_depth(depth_path)
        if rgb.shape[:2] != depth.shape:
            raise CorruptFrame(f"{depth_path}: depth {depth.shape} does not match RGB {rgb.shape[:2]} of {rgb_path}")
        depth, disp, valid = fill_invalid(depth, depth < 1e-5)
        rgb = cv2.resize(rgb, SIZE, interpolation=cv2.INTER_CUBIC)
        depth = cv2.resize(depth, SIZE, interpolation=cv2.INTER_LINEAR)
        disp = cv2.resize(disp, SIZE, interpolation=cv2.INTER_LINEAR)
        valid = cv2.resize(valid.astype(np.float32), SIZE, interpolation=cv2.INTER_LINEAR) > 0.5
        K = (FOCAL[0] / 2, FOCAL[1] / 2, PRINCIPAL_POINT[0] / 2, PRINCIPAL_POINT[1] / 2)
        return GTFrame(rgb, depth, disp, valid, K, source=str(depth_path))


BUILDER = GMUKitchens
