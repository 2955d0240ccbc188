"""3D Ken Burns (Niklaus et al. 2019): single rendered views, depth in renderer units (non-metric).

Layout under ``--root`` (the extracted archives side by side)::

    <scene>-<flying|walking>/<NNNNN>-<tl|tr|bl|br>-image.png
    <scene>-<flying|walking>/<NNNNN>-meta.json                   ({"fltFov": degrees, ...})
    <scene>-<flying|walking>-depth/<NNNNN>-<view>-depth.exr       (one float channel)

Conversions:
- depth = raw * ``depth_scale`` (default 1e-3, CUT3R). **Uncertain:** the author documents no physical unit,
  so the reader sets ``metric = False``; raw values > ``max_raw_depth`` (default 20000, CUT3R), <= 0 or
  non-finite are invalid. Treated as planar z (CUT3R unprojects it planar; the author warps with f*b/depth).
- K: ``fx = fy = (max(W, H) / 2) / tan(fltFov / 2)`` (the author's depth-to-points script; equal to the
  reference's ``(W/2)/tan(fov/2)`` on the square 512x512 images), ``cx = W/2``, ``cy = H/2``; W, H from the image.
- Not a video dataset by default: one :class:`SequenceRef` per ``<scene>-<mode>`` folder with ``video=False``;
  frame ids are ``"NNNNN-<view>"``; all four views of the 2x2 stereo grid are kept by default (``views``).
  ``video=True`` (the paper's dataset table, 526 videos of 76K frames: one view) makes one video per
  ``(folder, view)``, the samples in their numbered order, e.g. ``--option video=true --option views=tl``.
- The dataset has no splits: ``split`` is ignored.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .base import CorruptFrame, RawFrame, Reader, SequenceRef, option_names, safe_name
from .io import read_exr, read_rgb

VIEWS = ("tl", "tr", "bl", "br")
MODES = ("flying", "walking")


class KenBurns3DReader(Reader):
    name = "3dkenburns"
    metric = False
    video = False
    layout = (
        "<scene>-<flying|walking>/<NNNNN>-<view>-image.png + <NNNNN>-meta.json, "
        "depth in <scene>-<mode>-depth/<NNNNN>-<view>-depth.exr"
    )

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        depth_scale: float = 1e-3,
        max_raw_depth: float = 20000.0,
        views: str | tuple[str, ...] = VIEWS,
        video: bool = False,
    ) -> None:
        views = option_names(views)
        super().__init__(root, split, depth_scale=depth_scale, max_raw_depth=max_raw_depth, views=list(views),
                         video=bool(video))
        self.video = bool(video)  # the paper's dataset table counts 526 3DKenBurns videos
        bad = [v for v in views if v not in VIEWS]
        if bad:
            raise ValueError(f"3dkenburns: views {bad} not in {VIEWS}")
        self.depth_scale = float(depth_scale)
        self.max_raw_depth = float(max_raw_depth)
        self.views = tuple(views)

    def _scene_dirs(self) -> list[Path]:
        if not self.root.is_dir():
            return []
        return sorted(p for p in self.root.iterdir() if p.is_dir() and p.name.rsplit("-", 1)[-1] in MODES)

    def check_layout(self) -> None:
        self.require(self.root)
        scenes = self._scene_dirs()
        if not scenes:
            self.require(self.root / "<scene>-flying")
        first = scenes[0]
        self.require(self.root / f"{first.name}-depth")
        metas = sorted(first.glob("*-meta.json"))
        if not metas:
            self.require(first / "<NNNNN>-meta.json")

    def sequences(self) -> list[SequenceRef]:
        seqs = self._image_sequences()
        if not self.video:
            return seqs
        # video=True: one video per (folder, view), the samples in their numbered order
        return [SequenceRef(name=f"{s.name}/{v}", frame_ids=ids, video=True, extra=s.extra)
                for s in seqs for v in self.views
                if (ids := [i for i in s.frame_ids if str(i).rsplit("-", 1)[1] == v])]

    def _image_sequences(self) -> list[SequenceRef]:
        seqs = []
        for scene in self._scene_dirs():
            ids, metas = [], sorted(scene.glob("*-meta.json"))
            for meta in metas:
                sample = meta.name[: -len("-meta.json")]
                for v in self.views:
                    if (scene / f"{sample}-{v}-image.png").exists():
                        ids.append(f"{sample}-{v}")
                    else:
                        self.skip_input(scene / f"{sample}-{v}-image.png", "view image missing")
            named = {m.name[: -len("-meta.json")] for m in metas}
            orphans = sorted({p.name.rsplit("-", 2)[0] for p in scene.glob("*-image.png")
                              if p.name.rsplit("-", 2)[1] in self.views} - named)
            for sample in orphans:  # images without the meta.json that holds their fltFov
                self.skip_input(scene / f"{sample}-meta.json", "meta.json missing for its view images")
            if not metas and not orphans:
                self.skip_input(scene, "no <sample>-meta.json")
            if ids:
                seqs.append(SequenceRef(name=safe_name(scene.name), frame_ids=ids, video=False, extra={"dir": scene.name}))
        return seqs

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        scene = self.root / seq.extra["dir"]
        sample, view = str(frame_id).rsplit("-", 1)
        rgb = read_rgb(scene / f"{sample}-{view}-image.png")
        depth_path = self.root / f"{scene.name}-depth" / f"{sample}-{view}-depth.exr"
        raw = read_exr(depth_path, 0)
        if raw.shape != rgb.shape[:2]:
            raise CorruptFrame(f"{depth_path}: depth {raw.shape} does not match image {rgb.shape[:2]}")
        meta_path = scene / f"{sample}-meta.json"
        try:
            fov = float(json.loads(meta_path.read_text())["fltFov"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CorruptFrame(f"{meta_path}: cannot read fltFov ({e})") from e
        if not 0.0 < fov < 180.0:
            raise CorruptFrame(f"{meta_path}: fltFov {fov} is not in (0, 180) degrees")
        h, w = raw.shape
        f = (max(w, h) / 2.0) / math.tan(math.radians(fov) / 2.0)
        mask = np.isfinite(raw) & (raw > 0) & (raw <= self.max_raw_depth)
        depth = (raw * self.depth_scale).astype(np.float32)
        K = np.array([f, f, w / 2.0, h / 2.0], dtype=np.float64)
        return RawFrame(rgb=rgb, depth=depth, mask=mask, K=K, frame_id=frame_id)


READER = KenBurns3DReader
