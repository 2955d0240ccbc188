"""ScanNet v2 test scenes as released by ``gen_scannet_video.py``.

Layout (the ``.sens`` export)::

    scans_test/<scene>/color/<n>.jpg                    1296x968 RGB
    scans_test/<scene>/depth/<n>.png                    640x480 uint16 millimetres
    scans_test/<scene>/intrinsic/intrinsic_depth.txt    4x4 matrix (np.loadtxt)

The first 100 scenes (sorted names; folders only), frames sorted by integer name and taken ``[:270:3]``
(90 frames). Depth = png / 1000; invalid: NaN or < 1e-5. The RGB is resized to the depth resolution with
``cv2.INTER_CUBIC``, then 8 pixels are cut from every border (-> 464x624) with cx, cy -= 8. No centre crop.
Clips are written under ``scans_test/<scene>/`` as released.
"""

from __future__ import annotations

import cv2
import numpy as np

from data_prep.readers.base import CorruptFrame

from .common import BenchmarkBuilder, Clip, GTFrame, even_trim, fill_invalid
from .formats import read_mm_depth, read_rgb

MAX_SCENES = 100
MAX_FRAMES = 90 * 3
STRIDE = 3
BORDER = 8


class ScanNet(BenchmarkBuilder):
    name = "scannet"
    layout = "scans_test/<scene>/{color/<n>.jpg, depth/<n>.png, intrinsic/intrinsic_depth.txt}"
    crop = None
    video_quality = 9
    split = "scans_test"

    def check_layout(self) -> None:
        self.require(self.root / self.split)

    def clips(self) -> list[Clip]:
        base = self.root / self.split
        scenes = sorted(p.name for p in base.iterdir() if p.is_dir())[:MAX_SCENES]
        out = []
        for scene in scenes:
            names = sorted((p.name for p in (base / scene / "color").glob("*.jpg")), key=lambda n: int(n[:-4]))
            if names:
                out.append(Clip(f"{self.split}/{scene}", names[:MAX_FRAMES:STRIDE]))
        return out

    def load_frame(self, clip: Clip, item: str) -> GTFrame:
        scene_dir = self.root / clip.seq
        intr_path = scene_dir / "intrinsic" / "intrinsic_depth.txt"
        try:
            intr = np.loadtxt(intr_path)
            fx, fy, cx, cy = (float(intr[0, 0]), float(intr[1, 1]), float(intr[0, 2]), float(intr[1, 2]))
        except (OSError, ValueError, IndexError) as e:
            raise CorruptFrame(f"{intr_path}: expected a 4x4 intrinsics matrix readable by np.loadtxt ({e})") from e
        rgb = read_rgb(scene_dir / "color" / item)
        depth_path = scene_dir / "depth" / (item[:-4] + ".png")
        depth = read_mm_depth(depth_path)
        rgb = cv2.resize(rgb, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_CUBIC)
        depth, disp, valid = fill_invalid(depth, np.isnan(depth) | (depth < 1e-5))
        b = slice(BORDER, -BORDER)
        frame = GTFrame(rgb[b, b], depth[b, b], disp[b, b], valid[b, b], (fx, fy, cx - BORDER, cy - BORDER),
                        source=str(depth_path))
        return even_trim(frame)


BUILDER = ScanNet
