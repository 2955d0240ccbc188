"""Hypersim (Roberts et al. 2021): photorealistic indoor renders, ~100 keyframes per camera trajectory.

Layout under ``--root``::

    metadata_camera_parameters.csv                         (ml-hypersim contrib/mikeroberts3000; optional)
    metadata_images_split_scene_v1.csv                     (official split; optional)
    ai_VVV_NNN/images/scene_cam_XX_geometry_hdf5/frame.IIII.depth_meters.hdf5      (key "dataset")
    ai_VVV_NNN/images/scene_cam_XX_geometry_hdf5/frame.IIII.render_entity_id.hdf5
    ai_VVV_NNN/images/scene_cam_XX_final_hdf5/frame.IIII.color.hdf5                (linear HDR)
    ai_VVV_NNN/images/scene_cam_XX_final_preview/frame.IIII.tonemap.jpg

Conversions:
- depth: ``depth_meters`` is the Euclidean **ray distance** in metres (maintainer, ml-hypersim #9), converted
  to planar z with :func:`gcrafter.geometry.ray_distance_to_depth`. Rays pass through the pixel centres of
  the renderer, ``(u + 0.5, v + 0.5)`` in the image frame whose principal point is ``(cx, cy)`` below
  (``ray_pixel_offset = 0.5``); for a centred camera this is exactly CUT3R's ``x = u - W/2 + 0.5``.
- invalid: NaN / non-positive distance, or ``render_entity_id == -1`` (when that file exists).
- K from the scene's CSV row (``M_proj``; W, H read from the file): ``fx = M00 W/2``, ``cx = (1 - M02) W/2``,
  ``fy = M11 H/2``, ``cy = (1 + M12) H/2`` (CUT3R). Fallback when the CSV or the scene's row is missing
  (logged): the standard camera, 60 degrees horizontal FoV, ``fx = fy = (W/2)/tan(30 deg)``, centred
  (886.81, 512, 384 at 1024x768).
- **Uncertain, tilt-shift scenes** (``use_camera_physical`` with a lens shift: off-centre ``M02, M12``,
  possibly skew ``M01``): ``tilt_shift="exact"`` (default) keeps them with their off-centre principal point,
  which makes the ray->z conversion exact for any unskewed pinhole; ``"skip"`` drops every off-centre
  scene; ``"centred"`` reproduces CUT3R (centred rays, ``f = (fx + fy) / 2``). Skewed cameras cannot be
  expressed by ``K = (fx, fy, cx, cy)`` and are always skipped (CUT3R skips them too); skipped scenes are
  logged and listed in ``self.skipped``.
- RGB: ``rgb_source="auto"`` tone-maps ``color.hdf5`` as CUT3R does (gamma 1/2.2, 90th-percentile brightness
  of valid pixels -> 0.8) and falls back to ``tonemap.jpg`` when the HDF5 is absent; ``"hdf5"`` / ``"jpg"``
  force one source.
- Videos: one per (scene, camera), frames in frame-id order with missing frames skipped (real ids). When
  ``metadata_images_split_scene_v1.csv`` exists and ``use_split_csv``, only frames with
  ``included_in_public_release`` and ``split_partition_name == split`` (``train``/``val``/``test``) are kept.
"""

from __future__ import annotations

import csv
import logging
import math
import re
from pathlib import Path

import h5py
import numpy as np
import torch

from gcrafter.geometry import ray_distance_to_depth

from .base import CorruptFrame, LayoutError, RawFrame, Reader, SequenceRef, safe_name
from .files import subfolders
from .io import read_rgb

log = logging.getLogger(__name__)
_FRAME = re.compile(r"^frame\.(\d+)\.depth_meters\.hdf5$")
_COLOUR_FRAME = re.compile(r"^frame\.(\d+)\.(?:color\.hdf5|tonemap\.jpg)$")
_CAM = re.compile(r"^scene_(cam_\d+)_geometry_hdf5$")
_SPLIT_ALIASES = {"valid": "val"}
TILT_SHIFT_MODES = ("exact", "skip", "centred")
RGB_SOURCES = ("auto", "hdf5", "jpg")


def read_hdf5_dataset(path: Path) -> np.ndarray:
    """The ``"dataset"`` array of a Hypersim HDF5 file; CorruptFrame naming the path otherwise."""
    try:
        with h5py.File(path, "r") as f:
            return np.asarray(f["dataset"][()])
    except (OSError, KeyError) as e:
        raise CorruptFrame(f"{path}: cannot read HDF5 key 'dataset' ({e})") from e


def tonemap_cut3r(color: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear HDR ``[H, W, 3]`` -> uint8 RGB, CUT3R's tone map (gamma 1/2.2, 90th pct brightness -> 0.8)."""
    color = np.nan_to_num(color.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    gamma = 1.0 / 2.2
    if not valid.any():
        scale = 1.0
    else:
        brightness = 0.3 * color[..., 0] + 0.59 * color[..., 1] + 0.11 * color[..., 2]  # [H, W]
        current = np.percentile(brightness[valid], 90)
        scale = 0.0 if current < 1e-4 else np.power(0.8, 1.0 / gamma) / current
    out = np.clip(np.power(np.maximum(scale * color, 0.0), gamma), 0.0, 1.0)
    return (out * 255).astype(np.uint8)


class HypersimReader(Reader):
    name = "hypersim"
    metric = True
    video = True
    layout = (
        "ai_VVV_NNN/images/scene_cam_XX_geometry_hdf5/frame.IIII.depth_meters.hdf5 (+ _final_hdf5 color or "
        "_final_preview tonemap.jpg), metadata_camera_parameters.csv at the root"
    )

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        camera_csv: str | Path | None = None,
        tilt_shift: str = "exact",
        rgb_source: str = "auto",
        use_split_csv: bool = True,
        ray_pixel_offset: float = 0.5,
        fallback_fov_deg: float = 60.0,
        video: bool = True,
    ) -> None:
        super().__init__(
            root, _SPLIT_ALIASES.get(split, split), camera_csv=None if camera_csv is None else str(camera_csv),
            tilt_shift=tilt_shift, rgb_source=rgb_source, use_split_csv=use_split_csv,
            ray_pixel_offset=ray_pixel_offset, fallback_fov_deg=fallback_fov_deg, video=bool(video),
        )
        self.video = bool(video)  # False: images only, as the paper's dataset table has Hypersim
        if tilt_shift not in TILT_SHIFT_MODES:
            raise ValueError(f"hypersim: tilt_shift={tilt_shift!r}; expected one of {TILT_SHIFT_MODES}")
        if rgb_source not in RGB_SOURCES:
            raise ValueError(f"hypersim: rgb_source={rgb_source!r}; expected one of {RGB_SOURCES}")
        self.camera_csv = Path(camera_csv) if camera_csv else self.root / "metadata_camera_parameters.csv"
        self.tilt_shift = tilt_shift
        self.rgb_source = rgb_source
        self.use_split_csv = use_split_csv
        self.ray_pixel_offset = float(ray_pixel_offset)
        self.fallback_fov_deg = float(fallback_fov_deg)

    # ---- listing -------------------------------------------------------------------------------
    def _scenes(self) -> list[Path]:
        return subfolders(self.root, "images")

    def check_layout(self) -> None:
        self.require(self.root)
        scenes = self._scenes()
        if not scenes:
            self.require(self.root / "ai_VVV_NNN" / "images")
        if not any(_CAM.match(p.name) for p in (scenes[0] / "images").iterdir()):
            self.require(scenes[0] / "images" / "scene_cam_00_geometry_hdf5")

    def _camera_rows(self) -> dict[str, dict[str, str]]:
        if not self.camera_csv.exists():
            log.warning("hypersim: %s missing; every scene uses the standard 60-degree camera", self.camera_csv)
            return {}
        with open(self.camera_csv, newline="") as f:
            reader = csv.DictReader(f)
            if "scene_name" not in (reader.fieldnames or ()):
                raise LayoutError(f"{self.camera_csv}: expected a scene_name column, got {reader.fieldnames}")
            return {r["scene_name"]: r for r in reader}

    def _split_frames(self) -> dict[tuple[str, str], set[int]] | None:
        path = self.root / "metadata_images_split_scene_v1.csv"
        if not (self.use_split_csv and path.exists()):
            return None
        keep: dict[tuple[str, str], set[int]] = {}
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            need = {"scene_name", "camera_name", "frame_id", "included_in_public_release", "split_partition_name"}
            if not need <= set(reader.fieldnames or ()):
                raise LayoutError(f"{path}: expected columns {sorted(need)}, got {reader.fieldnames}")
            for r in reader:
                if r["included_in_public_release"].strip().lower() == "true" and r["split_partition_name"] == self.split:
                    keep.setdefault((r["scene_name"], r["camera_name"]), set()).add(int(r["frame_id"]))
        return keep

    @staticmethod
    def _m_proj(row: dict[str, str]) -> np.ndarray:
        try:
            return np.array([[float(row[f"M_proj_{i}{j}"]) for j in range(4)] for i in range(4)])
        except (KeyError, ValueError) as e:
            raise LayoutError(f"hypersim: camera CSV row of {row.get('scene_name')} lacks M_proj_ij ({e})") from e

    def _camera_status(self, scene: str, row: dict[str, str] | None) -> str | None:
        """Why the scene's camera is skipped, or None to keep it."""
        if row is None:
            return None
        m = self._m_proj(row)
        if abs(m[0, 1]) > 1e-9:
            return f"skewed camera (M_proj_01 = {m[0, 1]})"
        if self.tilt_shift == "skip" and (abs(m[0, 2]) > 1e-9 or abs(m[1, 2]) > 1e-9):
            return f"tilt-shift camera (M_proj_02 = {m[0, 2]}, M_proj_12 = {m[1, 2]}) and tilt_shift='skip'"
        return None

    def sequences(self) -> list[SequenceRef]:
        rows = self._camera_rows()
        split = self._split_frames()
        seqs = []
        for scene in self._scenes():
            row = rows.get(scene.name)
            if rows and row is None:
                log.warning("hypersim: %s not in %s; using the standard 60-degree camera", scene.name, self.camera_csv)
            reason = self._camera_status(scene.name, row)
            if reason:
                self.skip_input(scene.name, reason)
                continue
            cams = sorted(m.group(1) for p in (scene / "images").iterdir() if (m := _CAM.match(p.name)))
            for cam in cams:
                geo = scene / "images" / f"scene_{cam}_geometry_hdf5"
                found = {int(m.group(1)) for p in geo.iterdir() if (m := _FRAME.match(p.name))}
                for sub in ("final_hdf5", "final_preview"):  # a colour frame without its depth file is a
                    folder = scene / "images" / f"scene_{cam}_{sub}"  # CorruptFrame when loaded, not unlisted
                    if folder.is_dir():
                        found |= {int(m.group(1)) for p in folder.iterdir() if (m := _COLOUR_FRAME.match(p.name))}
                ids = sorted(found)
                if split is not None:
                    allowed = split.get((scene.name, cam), set())
                    ids = [i for i in ids if i in allowed]
                if ids:
                    extra = {"scene": scene.name, "cam": cam, "row": row}
                    seqs.append(SequenceRef(name=safe_name(f"{scene.name}/{cam}"), frame_ids=ids, extra=extra))
        return seqs

    # ---- loading -------------------------------------------------------------------------------
    def intrinsics(self, row: dict[str, str] | None, width: int, height: int) -> np.ndarray:
        """``(fx, fy, cx, cy)`` of a WxH frame from the scene's CSV row (or the standard camera if None)."""
        if row is None:
            f = (width / 2.0) / math.tan(math.radians(self.fallback_fov_deg) / 2.0)
            return np.array([f, f, width / 2.0, height / 2.0], dtype=np.float64)
        m = self._m_proj(row)
        return np.array(
            [m[0, 0] * width / 2.0, m[1, 1] * height / 2.0, (1.0 - m[0, 2]) * width / 2.0, (1.0 + m[1, 2]) * height / 2.0],
            dtype=np.float64,
        )

    def _rgb(self, scene: Path, cam: str, i: int, entity_valid: np.ndarray) -> np.ndarray:
        h5 = scene / "images" / f"scene_{cam}_final_hdf5" / f"frame.{i:04d}.color.hdf5"
        jpg = scene / "images" / f"scene_{cam}_final_preview" / f"frame.{i:04d}.tonemap.jpg"
        if self.rgb_source == "jpg" or (self.rgb_source == "auto" and not h5.exists() and jpg.exists()):
            return read_rgb(jpg)
        color = read_hdf5_dataset(h5)
        if color.ndim != 3 or color.shape[-1] < 3:
            raise CorruptFrame(f"{h5}: expected colour [H, W, 3], got {color.shape}")
        return tonemap_cut3r(color[..., :3], entity_valid)

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        scene = self.root / seq.extra["scene"]
        cam = seq.extra["cam"]
        i = int(frame_id)
        geo = scene / "images" / f"scene_{cam}_geometry_hdf5"
        dist = read_hdf5_dataset(geo / f"frame.{i:04d}.depth_meters.hdf5").astype(np.float32)
        if dist.ndim != 2:
            raise CorruptFrame(f"{geo / f'frame.{i:04d}.depth_meters.hdf5'}: expected [H, W], got {dist.shape}")
        h, w = dist.shape
        entity_valid = np.ones((h, w), dtype=bool)
        ent_path = geo / f"frame.{i:04d}.render_entity_id.hdf5"
        if ent_path.exists():
            ent = read_hdf5_dataset(ent_path)
            if ent.shape != dist.shape:
                raise CorruptFrame(f"{ent_path}: shape {ent.shape} does not match depth {dist.shape}")
            entity_valid = ent != -1
        mask = np.isfinite(dist) & (dist > 0) & entity_valid
        rgb = self._rgb(scene, cam, i, entity_valid)  # CUT3R's tone-map statistics use the entity mask only
        if rgb.shape[:2] != (h, w):
            raise CorruptFrame(f"{scene.name}/{cam} frame {i}: colour {rgb.shape[:2]} does not match depth {(h, w)}")
        K = self.intrinsics(seq.extra["row"], w, h)
        if self.tilt_shift == "centred":
            f = (K[0] + K[1]) / 2.0
            K_rays = np.array([f, f, w / 2.0, h / 2.0])
        else:
            K_rays = K.copy()
        K_rays[2:] -= self.ray_pixel_offset
        safe = np.where(mask, dist, 0.0).astype(np.float64)
        z = ray_distance_to_depth(torch.from_numpy(safe), torch.from_numpy(K_rays)).numpy().astype(np.float32)
        return RawFrame(rgb=rgb, depth=z, mask=mask, K=K, frame_id=i)


READER = HypersimReader
