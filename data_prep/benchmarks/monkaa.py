"""Monkaa (SceneFlow) as released by ``gen_monkaa_video.py``.

Layout::

    frames_cleanpass/<scene>/left/<n>.png   960x540 RGB
    disparity/<scene>/left/<n>.pfm          disparity in pixels (PFM, torchvision ``_read_pfm`` semantics)

Only the scenes of :data:`SCENE_DEPTH_CAPS` (the release's list: 8 scenes; the paper says 9 and does not
name them), sorted, first 110 frames (sorted by integer name). fx = fy = 1050, cx = 479.5, cy = 269.5 for
every frame; ``depth = 1050 / max(disp, 1e-3)`` (the baseline is implicitly 1). Invalid pixels: disp < 1,
or depth above the scene's cap. The stored disparity is ``disp / W`` (0 where invalid). No crop.
"""

from __future__ import annotations

import numpy as np

from data_prep.readers.base import CorruptFrame

from .common import DEPTH_EPS, BenchmarkBuilder, Clip, GTFrame
from .formats import read_pfm, read_rgb

MAX_FRAMES = 110
FOCAL = 1050.0
PRINCIPAL_POINT = (479.5, 269.5)
DISP_EPS = 1.0  # disparities below this (pixels) are invalid
# Per-scene depth caps (released); depth above the cap is invalid (far background / sky).
SCENE_DEPTH_CAPS = {
    "a_rain_of_stones_x2": 300,
    "funnyworld_x2": 100,
    "eating_x2": 70,
    "family_x2": 70,
    "flower_storm_x2": 300,
    "lonetree_x2": 100,
    "top_view_x2": 100,
    "treeflight_x2": 300,
}


class Monkaa(BenchmarkBuilder):
    name = "monkaa"
    layout = "{frames_cleanpass/<scene>/left/<n>.png, disparity/<scene>/left/<n>.pfm}"
    crop = None
    video_quality = 10

    def check_layout(self) -> None:
        self.require(self.root / "frames_cleanpass", self.root / "disparity")

    def clips(self) -> list[Clip]:
        base = self.root / "frames_cleanpass"
        out = []
        for scene in sorted(p.name for p in base.iterdir() if p.is_dir()):
            if scene not in SCENE_DEPTH_CAPS:
                continue
            names = sorted((p.name for p in (base / scene / "left").glob("*.png")), key=lambda n: int(n.split(".")[0]))
            if names:
                out.append(Clip(scene, names[:MAX_FRAMES]))
        return out

    def load_frame(self, clip: Clip, item: str) -> GTFrame:
        rgb_path = self.root / "frames_cleanpass" / clip.seq / "left" / item
        pfm_path = self.root / "disparity" / clip.seq / "left" / (item[:-4] + ".pfm")
        rgb = read_rgb(rgb_path)
        disp = read_pfm(pfm_path, slice_channels=1)[0]  # [H, W] float32, pixels
        if rgb.shape[:2] != disp.shape:
            raise CorruptFrame(f"{pfm_path}: disparity {disp.shape} does not match RGB {rgb.shape[:2]} of {rgb_path}")
        invalid = disp < DISP_EPS
        disp = np.clip(disp, 1e-3, None)
        depth = 1.0 * FOCAL / disp  # float32
        invalid = invalid | (depth > SCENE_DEPTH_CAPS[clip.seq]) | ~np.isfinite(depth)
        depth[invalid] = DEPTH_EPS
        disp[invalid] = 0.0
        disp = disp / rgb.shape[1]
        K = (FOCAL, FOCAL, *PRINCIPAL_POINT)
        return GTFrame(rgb, depth, disp, ~invalid, K, source=str(pfm_path))


BUILDER = Monkaa
