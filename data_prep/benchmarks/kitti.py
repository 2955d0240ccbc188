"""KITTI depth-annotated validation split as released by ``gen_kitti_video.py``.

Layout::

    data_depth_annotated/val/<drive>/proj_depth/groundtruth/image_02/<frame>.png   uint16 depth * 256
    raw_data/<date>/<drive>/image_02/data/<frame>.png                              RGB
    raw_data/<date>/calib_cam_to_cam.txt                                           line "P_rect_02: ..."

``<date>`` is the first 10 characters of ``<drive>``. One clip per drive, its first 110 GT frames
(sorted by integer name). Intrinsics from ``P_rect_02`` split on single spaces: fx = p[1], cx = p[3],
fy = p[6], cy = p[7]. Invalid pixels: depth < 1e-5 (the PNG's zeros). Odd sizes are trimmed to even,
then the clip is centre-cropped to 368x736. Clips are written under ``val/<drive>/`` as released.
"""

from __future__ import annotations

import functools
from pathlib import Path

from data_prep.readers.base import CorruptFrame, LayoutError

from .common import BenchmarkBuilder, Clip, GTFrame, even_trim, fill_invalid
from .formats import read_kitti_depth, read_rgb

CLIP_LENGTH = 110


@functools.lru_cache(maxsize=64)
def read_p_rect_02(path: Path) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` from the ``P_rect_02`` line of ``calib_cam_to_cam.txt`` (single-space split)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise LayoutError(f"kitti: cannot read calibration {path} ({e})") from e
    for line in lines:
        if line.startswith("P_rect_02"):
            p = line.split(" ")
            try:
                return float(p[1]), float(p[6]), float(p[3]), float(p[7])
            except (IndexError, ValueError) as e:
                raise CorruptFrame(
                    f"{path}: cannot parse {line!r}; expected 'P_rect_02: fx 0 cx tx 0 fy cy ty ...' separated by single spaces"
                ) from e
    raise CorruptFrame(f"{path}: no line starting with 'P_rect_02'")


class Kitti(BenchmarkBuilder):
    name = "kitti"
    layout = "data_depth_annotated/val/<drive>/proj_depth/groundtruth/image_02/*.png + raw_data/<date>/<drive>/image_02/data/*.png"
    crop = (368, 736)
    video_quality = 10
    split = "val"

    def check_layout(self) -> None:
        self.require(self.root / "data_depth_annotated" / self.split, self.root / "raw_data")

    def clips(self) -> list[Clip]:
        base = self.root / "data_depth_annotated" / self.split
        out = []
        for drive in sorted(p.name for p in base.iterdir() if p.is_dir()):
            gt_dir = base / drive / "proj_depth" / "groundtruth" / "image_02"
            names = sorted((p.name for p in gt_dir.glob("*.png")), key=lambda n: int(n[:-4]))
            if names:
                out.append(Clip(f"{self.split}/{drive}", names[:CLIP_LENGTH]))
        return out

    def load_frame(self, clip: Clip, item: str) -> GTFrame:
        drive = clip.seq.split("/", 1)[1]
        date = drive[:10]
        gt_path = self.root / "data_depth_annotated" / self.split / drive / "proj_depth" / "groundtruth" / "image_02" / item
        rgb_path = self.root / "raw_data" / date / drive / "image_02" / "data" / item
        K = read_p_rect_02(self.root / "raw_data" / date / "calib_cam_to_cam.txt")
        rgb = read_rgb(rgb_path)
        depth = read_kitti_depth(gt_path)
        if rgb.shape[:2] != depth.shape:
            raise CorruptFrame(f"{rgb_path}: RGB {rgb.shape[:2]} does not match depth {depth.shape} of {gt_path}")
        depth, disp, valid = fill_invalid(depth, depth < 1e-5)
        return even_trim(GTFrame(rgb, depth, disp, valid, K, source=str(gt_path)))


BUILDER = Kitti
