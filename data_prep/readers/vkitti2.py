"""Virtual KITTI 2 (Cabon et al. 2020): synthetic clones of 5 KITTI sequences in 10 variations, metric, video.

Layout (``--root`` is the merged tree of the rgb, depth and textgt archives; the unmerged
``vkitti_2.0.3_{rgb,depth,textgt}/`` folders side by side under ``--root`` are accepted too)::

    <root>/Scene{01,02,06,18,20}/<variation>/frames/rgb/Camera_{0,1}/rgb_FFFFF.jpg
                                             frames/depth/Camera_{0,1}/depth_FFFFF.png    uint16, cm
                                             intrinsic.txt      header "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]"

One video per ``(scene, variation, camera)`` (``cameras``, default both; ``variations``, default all found).
Depth: raw / 100 -> metres, planar z. Invalid: raw 0 and raw > ``far_raw`` (65500, MotionCrafter's
``> 65500``; the sky and everything beyond 655 m is stored as 65535). Intrinsics: the ``intrinsic.txt`` row of
the frame and camera (typically 725.0087, 725.0087, 620.5, 187.0 at 1242x375), columns found by header name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import CorruptFrame, RawFrame, Reader, SequenceRef, option_names, safe_name
from .files import check_principal_point, numbered_files
from .io import read_png_uint16, read_rgb

_COLUMNS = ("frame", "cameraID", "K[0,0]", "K[1,1]", "K[0,2]", "K[1,2]")


class VKITTI2Reader(Reader):
    name = "vkitti2"
    metric = True
    video = True
    layout = (
        "<root>/Scene<NN>/<variation>/{frames/rgb/Camera_<c>/rgb_FFFFF.jpg, "
        "frames/depth/Camera_<c>/depth_FFFFF.png, intrinsic.txt}"
    )

    def __init__(
        self,
        root,
        split: str = "train",
        cameras: str | tuple[str, ...] = ("Camera_0", "Camera_1"),
        variations: str | tuple[str, ...] | None = None,
        far_raw: int = 65500,
    ) -> None:
        cameras = option_names(cameras)
        variations = (option_names(variations) or None) if variations is not None else None
        super().__init__(root, split, cameras=list(cameras), far_raw=int(far_raw),
                         variations=list(variations) if variations else None)
        self.cameras = cameras
        self.variations = tuple(variations) if variations else None
        self.far_raw = int(far_raw)
        parts = sorted(p for p in self.root.glob("vkitti_2*") if p.is_dir()) if self.root.is_dir() else []
        self.parts = [self.root, *parts]  # where each relative path is looked up, in order
        self._intrinsics: dict[str, dict[tuple[int, int], np.ndarray]] = {}

    def _find(self, rel: str) -> Path:
        """The first existing ``part / rel``; ``root / rel`` if none exists (so errors name the merged path)."""
        for part in self.parts:
            if (part / rel).exists():
                return part / rel
        return self.root / rel

    def _variation_dirs(self) -> list[str]:
        """``Scene<NN>/<variation>`` relative paths that have an RGB folder in some part, sorted."""
        found = set()
        for part in self.parts:
            for v in part.glob("Scene*/*/frames/rgb"):
                rel = v.parent.parent.relative_to(part).as_posix()
                if self.variations is None or rel.split("/")[1] in self.variations:
                    found.add(rel)
        return sorted(found)

    def check_layout(self) -> None:
        self.require(self.root)
        rels = self._variation_dirs()
        if not rels:
            raise self.layout_error(self.root / "Scene<NN>" / "<variation>" / "frames" / "rgb", "no variation folder")
        for rel in rels:
            self.require(self._find(f"{rel}/frames/depth"), self._find(f"{rel}/intrinsic.txt"))

    def sequences(self) -> list[SequenceRef]:
        self.check_layout()
        seqs = []
        for rel in self._variation_dirs():
            for cam in self.cameras:
                frames = numbered_files(self._find(f"{rel}/frames/rgb/{cam}"), r"rgb_(\d+)\.jpg")
                if not frames:
                    self.skip_input(f"{rel}/frames/rgb/{cam}", "no rgb_NNNNN.jpg frame")
                else:
                    digits = len(next(iter(frames.values()))) - len("rgb_.jpg")
                    extra = {"rel": rel, "camera": cam, "digits": digits}
                    seqs.append(SequenceRef(safe_name(f"{rel}/{cam}"), list(frames), True, extra))
        return seqs

    def _table(self, path: Path) -> dict[tuple[int, int], np.ndarray]:
        table = self._intrinsics.get(str(path))
        if table is not None:
            return table
        try:
            lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
            col = [lines[0].index(c) for c in _COLUMNS]
            table = {
                (int(float(r[col[0]])), int(float(r[col[1]]))): np.array([float(r[i]) for i in col[2:]], np.float64)
                for r in lines[1:]
            }
        except (OSError, IndexError, ValueError) as e:
            raise CorruptFrame(f"{path}: expected header '{' '.join(_COLUMNS)}' and one row per frame and camera ({e})") from e
        self._intrinsics[str(path)] = table
        return table

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        rel, cam = seq.extra["rel"], seq.extra["camera"]
        num = f"{int(frame_id):0{seq.extra['digits']}d}"
        rgb_path = self._find(f"{rel}/frames/rgb/{cam}/rgb_{num}.jpg")
        rgb = read_rgb(rgb_path)
        raw = read_png_uint16(self._find(f"{rel}/frames/depth/{cam}/depth_{num}.png"))
        if raw.ndim == 3:
            raw = raw[..., 0]  # [H, W]
        path = self._find(f"{rel}/intrinsic.txt")
        cam_id = int(cam.rsplit("_", 1)[-1])
        K = self._table(path).get((int(frame_id), cam_id))
        if K is None:
            raise CorruptFrame(f"{path}: no row for frame {frame_id}, camera {cam_id}")
        check_principal_point(K, rgb.shape, f"{rgb_path} (K of {path})")
        mask = (raw > 0) & (raw <= self.far_raw)
        depth = raw.astype(np.float32) / 100.0  # [H, W] metres
        return RawFrame(rgb, depth, mask, K.copy(), frame_id)


READER = VKITTI2Reader
