"""Mid-Air (Fonder & Van Droogenbroeck 2019): drone flights in UE4 (AirSim), 25 fps, 1024x1024, 90 degree FoV.

Layout under ``--root`` (the ``MidAir`` folder)::

    <Env>_training/<climate>/color_left/trajectory_XXXX/NNNNNN.JPEG
    <Env>_training/<climate>/depth/trajectory_XXXX/NNNNNN.PNG              (float16 bits in uint16)
    <Env>_training/<climate>/stereo_disparity/trajectory_XXXX/NNNNNN.PNG   (float16 bits; depth_source="disparity")
    <Env>_training/<climate>/segmentation/trajectory_XXXX/NNNNNN.PNG       (only read when sky_class is set)

``<Env>`` is ``Kite``, ``PLE``...; ``split="train"`` reads the ``*_training`` folders, ``"test"`` the ``*_test``.

Conversions:
- ``depth_source="depth"`` (default): the PNG is the Euclidean **ray distance** (range map, maintainer in
  M4Depth #6) in metres, converted to planar z with :func:`gcrafter.geometry.ray_distance_to_depth`, rays
  through the renderer's pixel centres ``(u + 0.5, v + 0.5)`` (``ray_pixel_offset = 0.5``).
  ``"disparity"``: ``z = fx * baseline / disp`` (``baseline = 1`` m: M4Depth's ``z = 512 / disp``).
- **Uncertain, sky:** the dataset does not document the sky value. Default: invalid where non-finite, <= 0,
  or ``>= max_distance`` (1250 m, the range the official viewer displays; applied to the raw range for
  ``depth``, to z for ``disparity``). ``sky_class`` (default None) additionally masks that label of the
  segmentation PNGs.
- K: constant 90 degree FoV (``fov_deg``): ``fx = fy = (W/2)/tan(45 deg) = W/2``, ``cx = W/2``, ``cy = H/2``
  (512 each at 1024x1024), W, H read from the file.
- One video per (environment, climate, trajectory), frames in numeric order, every ``frame_step``-th frame
  (1 = native 25 fps; M4Depth uses 4).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from gcrafter.geometry import disparity_to_depth, ray_distance_to_depth

from .base import CorruptFrame, RawFrame, Reader, SequenceRef, safe_name
from .io import read_png_float16, read_rgb

DEPTH_SOURCES = ("depth", "disparity")
_SPLIT_SUFFIX = {"train": "_training", "test": "_test"}
_COLOUR_EXTS = (".JPEG", ".jpeg", ".jpg", ".JPG", ".png", ".PNG")
_NUM = re.compile(r"^(\d+)$")


def read_labels(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """Class ids ``[H, W]`` of a label PNG (palette indices kept, unlike cv2); CorruptFrame otherwise."""
    try:
        with Image.open(path) as im:
            seg = np.asarray(im)
    except (OSError, ValueError) as e:
        raise CorruptFrame(f"{path}: cannot decode segmentation PNG ({e})") from e
    if seg.ndim == 3:
        seg = seg[..., 0]
    if seg.shape != shape:
        raise CorruptFrame(f"{path}: segmentation {seg.shape} does not match image {shape}")
    return seg


class MidAirReader(Reader):
    name = "midair"
    metric = True
    video = True
    layout = (
        "<Env>_training/<climate>/color_left/trajectory_XXXX/NNNNNN.JPEG + "
        "depth/trajectory_XXXX/NNNNNN.PNG (float16-in-PNG ray distance)"
    )

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        depth_source: str = "depth",
        max_distance: float = 1250.0,
        sky_class: int | None = None,
        fov_deg: float = 90.0,
        baseline: float = 1.0,
        ray_pixel_offset: float = 0.5,
        frame_step: int = 1,
        camera: str = "color_left",
    ) -> None:
        super().__init__(
            root, split, depth_source=depth_source, max_distance=max_distance, sky_class=sky_class,
            fov_deg=fov_deg, baseline=baseline, ray_pixel_offset=ray_pixel_offset, frame_step=frame_step,
            camera=camera,
        )
        if depth_source not in DEPTH_SOURCES:
            raise ValueError(f"midair: depth_source={depth_source!r}; expected one of {DEPTH_SOURCES}")
        if frame_step < 1:
            raise ValueError(f"midair: frame_step must be >= 1, got {frame_step}")
        self.depth_source = depth_source
        self.max_distance = float(max_distance)
        self.sky_class = sky_class
        self.fov_deg = float(fov_deg)
        self.baseline = float(baseline)
        self.ray_pixel_offset = float(ray_pixel_offset)
        self.frame_step = int(frame_step)
        self.camera = camera
        self.geometry_dir = "depth" if depth_source == "depth" else "stereo_disparity"

    def _climates(self) -> list[Path]:
        suffix = _SPLIT_SUFFIX.get(self.split, f"_{self.split}")
        if not self.root.is_dir():
            return []
        envs = sorted(p for p in self.root.iterdir() if p.is_dir() and p.name.endswith(suffix))
        return [c for e in envs for c in sorted(e.iterdir()) if c.is_dir() and (c / self.camera).is_dir()]

    def check_layout(self) -> None:
        self.require(self.root)
        climates = self._climates()
        if not climates:
            suffix = _SPLIT_SUFFIX.get(self.split, f"_{self.split}")
            self.require(self.root / f"Kite{suffix}" / "sunny" / self.camera)
        self.require(climates[0] / self.geometry_dir)

    def sequences(self) -> list[SequenceRef]:
        seqs = []
        for clim in self._climates():
            for traj in sorted(p for p in (clim / self.camera).iterdir() if p.is_dir()):
                colour = {}
                for p in traj.iterdir():
                    if p.suffix in _COLOUR_EXTS and _NUM.match(p.stem):
                        colour[int(p.stem)] = p.name
                ids = sorted(colour)[:: self.frame_step]
                if ids:
                    rel = traj.relative_to(self.root)  # <Env>/<climate>/<camera>/<trajectory>
                    extra = {
                        "climate_dir": clim.relative_to(self.root).as_posix(),
                        "traj": traj.name,
                        "colour": {i: colour[i] for i in ids},
                    }
                    name = safe_name(f"{rel.parts[0]}/{rel.parts[1]}/{traj.name}")
                    seqs.append(SequenceRef(name=name, frame_ids=ids, extra=extra))
        return seqs

    def _geometry_file(self, clim: Path, sub: str, traj: str, i: int) -> Path:
        d = clim / sub / traj
        for ext in (".PNG", ".png"):
            p = d / f"{i:06d}{ext}"
            if p.exists():
                return p
        return d / f"{i:06d}.PNG"

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        i = int(frame_id)
        clim = self.root / seq.extra["climate_dir"]
        traj = seq.extra["traj"]
        rgb = read_rgb(clim / self.camera / traj / seq.extra["colour"][i])
        geo_path = self._geometry_file(clim, self.geometry_dir, traj, i)
        raw = read_png_float16(geo_path)
        if raw.shape != rgb.shape[:2]:
            raise CorruptFrame(f"{geo_path}: {raw.shape} does not match image {rgb.shape[:2]}")
        h, w = raw.shape
        f = (w / 2.0) / math.tan(math.radians(self.fov_deg) / 2.0)
        K = np.array([f, f, w / 2.0, h / 2.0], dtype=np.float64)  # square pixels, horizontal FoV
        valid = np.isfinite(raw) & (raw > 0)
        if self.depth_source == "depth":
            mask = valid & (raw < self.max_distance)
            K_rays = K.copy()
            K_rays[2:] -= self.ray_pixel_offset
            safe = np.where(valid, raw, 0.0).astype(np.float64)
            z = ray_distance_to_depth(torch.from_numpy(safe), torch.from_numpy(K_rays)).numpy().astype(np.float32)
        else:
            z = disparity_to_depth(torch.from_numpy(raw), float(K[0]), self.baseline).numpy().astype(np.float32)
            mask = valid & (z < self.max_distance)
        if self.sky_class is not None:
            seg_path = self._geometry_file(clim, "segmentation", traj, i)
            mask &= read_labels(seg_path, (h, w)) != self.sky_class
        return RawFrame(rgb=rgb, depth=z, mask=mask, K=K, frame_id=i)


READER = MidAirReader
