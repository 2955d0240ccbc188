"""Tiny raw trees, in each dataset's own layout and file formats, for the mvs_synth, spring, structured3d,
synthia, tartanair, urbansyn and vkitti2 readers.

Every frame sees the same analytic scene: a tilted plane ``n . X = dist_t`` (OpenCV camera frame,
``dist_t = 3 + t`` metres for the t-th frame of a sequence, so frame order shows in the depth), with a sky or
sentinel band on the top two rows and a few special pixels. Each writer returns a :class:`Truth` with the
expected sequences, planar z (metres), validity, intrinsics and RGB of every frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import h5py
import numpy as np

from data_prep.readers.io import write_exr

NORMAL = np.array([0.15, -0.25, 1.0]) / np.linalg.norm([0.15, -0.25, 1.0])
SKY_ROWS = 2


@dataclass
class Truth:
    """What a reader must return for a tree: ``sequences`` name -> frame ids (in order); per ``(name, id)``
    the planar depth ``z`` [H, W] in metres, ``valid`` [H, W], ``K`` (fx, fy, cx, cy) and ``rgb`` [H, W, 3]."""

    root: Path
    video: bool
    sequences: dict[str, list] = field(default_factory=dict)
    z: dict = field(default_factory=dict)
    valid: dict = field(default_factory=dict)
    K: dict = field(default_factory=dict)
    rgb: dict = field(default_factory=dict)
    rgb_exact: bool = True  # False for JPEG sources

    def add(self, seq: str, fid, z, valid, K, rgb) -> None:
        self.sequences.setdefault(seq, []).append(fid)
        self.z[seq, fid], self.valid[seq, fid] = z, valid
        self.K[seq, fid], self.rgb[seq, fid] = np.asarray(K, np.float64), rgb


def rays(h: int, w: int, K) -> np.ndarray:
    """``K^-1 [u, v, 1]`` per pixel ``[H, W, 3]`` (pixel centres at integer coordinates)."""
    fx, fy, cx, cy = K
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)


def plane_z(h: int, w: int, K, dist: float) -> np.ndarray:
    """Planar depth ``[H, W]`` of the plane ``NORMAL . X = dist`` (metres)."""
    return dist / (rays(h, w, K) @ NORMAL)


def ray_norm(h: int, w: int, K) -> np.ndarray:
    return np.linalg.norm(rays(h, w, K), axis=-1)


def pattern_rgb(h: int, w: int, t: int) -> np.ndarray:
    """A smooth image whose three channels differ (catches BGR/RGB swaps) ``[H, W, 3]`` uint8."""
    v, u = np.mgrid[0:h, 0:w]
    r = 40 + (200 * u / max(w - 1, 1)).astype(int)
    g = 30 + (150 * v / max(h - 1, 1)).astype(int)
    b = np.full_like(r, 60 + 40 * t)
    return np.stack([r, g, b], -1).astype(np.uint8)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, 100] if path.suffix == ".jpg" else []
    assert cv2.imwrite(str(path), rgb[..., ::-1], params)


def write_png(path: Path, arr: np.ndarray) -> None:
    """An 8/16-bit PNG; 3-channel arrays are given in R, G, B order."""
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), arr[..., ::-1] if arr.ndim == 3 else arr)


def sky(h: int, w: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[:SKY_ROWS] = True
    return m


# --------------------------------------------------------------------------------------------------- Spring
def write_spring(root: Path, h: int = 12, w: int = 20) -> Truth:
    """``<root>/train/<NNNN>/...``: 2 sequences (3 and 2 frames, ids 1-based), disparity at 2x resolution with
    garbage at odd positions, a 2x sky map in the first sequence and a native one in the second."""
    truth = Truth(root, True)
    for s, (seq, n) in enumerate((("0001", 3), ("0002", 2))):
        d = root / "train" / seq
        rows = []
        for i in range(1, n + 1):
            K = (30.0 + i, 31.0 + i, 9.7, 5.9)
            rows.append(" ".join(f"{k:.6f}" for k in K))
            z = plane_z(h, w, K, 3.0 + i)
            disp = K[0] * 0.065 / z
            valid = ~sky(h, w)
            disp[sky(h, w)] = 0.5  # plausible disparity, but the sky map says sky
            disp[5, 7], valid[5, 7] = np.nan, False
            disp[6, 3], valid[6, 3] = 0.0, False
            big = np.full((2 * h, 2 * w), 999.0, np.float32)  # only [::2, ::2] may be read
            big[::2, ::2] = disp
            (d / "disp1_left").mkdir(parents=True, exist_ok=True)
            with h5py.File(d / "disp1_left" / f"disp1_left_{i:04d}.dsp5", "w") as f:
                f.create_dataset("disparity", data=big, compression="gzip")
            skymap = sky(h, w).astype(np.uint8)
            if s == 0:
                skymap = np.repeat(np.repeat(skymap, 2, 0), 2, 1)  # [2H, 2W]
            write_png(d / "maps" / "skymap_left" / f"skymap_left_{i:04d}.png", skymap)
            rgb = pattern_rgb(h, w, i)
            write_rgb(d / "frame_left" / f"frame_left_{i:04d}.png", rgb)
            truth.add(seq, i, z, valid, K, rgb)
        (d / "cam_data").mkdir(parents=True, exist_ok=True)
        (d / "cam_data" / "intrinsics.txt").write_text("\n".join(rows) + "\n")
        (d / "cam_data" / "extrinsics.txt").write_text("\n".join(" ".join(["1"] + ["0"] * 15) for _ in rows) + "\n")
    return truth


# ------------------------------------------------------------------------------------------------ MVS-Synth
def write_mvs_synth(root: Path, h: int = 12, w: int = 20) -> Truth:
    """``<root>/GTAV_720/<NNNN>/...``: 2 sequences of 3 frames; EXR channel Y in GTA units (10 x metres),
    +inf sky; per-frame JSON intrinsics."""
    truth = Truth(root, True)
    base = root / "GTAV_720"
    for seq in ("0000", "0001"):
        for i in range(3):
            K = (18.0 + i, 18.5, 9.2 + 0.1 * i, 6.3)
            z = plane_z(h, w, K, 3.0 + i)
            raw = (z * 10.0).astype(np.float32)
            valid = ~sky(h, w)
            raw[sky(h, w)] = np.inf
            raw[7, 4], valid[7, 4] = 0.0, False
            write_exr(base / seq / "depths" / f"{i:04d}.exr", raw, ["Y"])
            meta = {"f_x": K[0], "f_y": K[1], "c_x": K[2], "c_y": K[3], "extrinsic": np.eye(4).tolist()}
            (base / seq / "poses").mkdir(parents=True, exist_ok=True)
            (base / seq / "poses" / f"{i:04d}.json").write_text(json.dumps(meta))
            rgb = pattern_rgb(h, w, i)
            write_rgb(base / seq / "images" / f"{i:04d}.png", rgb)
            truth.add(seq, i, z, valid, K, rgb)
    (base / "num_images.json").write_text(json.dumps([3, 3]))
    return truth


# --------------------------------------------------------------------------------------------- Structured3D
def write_structured3d(root: Path, h: int = 36, w: int = 64) -> Truth:
    """``<root>/Structured3D/scene_XXXXX/2D_rendering/<room>/perspective/full/<pos>/...``: depth.png holds
    the RAY distance in mm (the reader's default reading); layout.json has the plane in the Structured3D
    camera frame (y up). A panorama folder and an ``empty`` config exist but are not read by default."""
    truth = Truth(root, False)
    base = root / "Structured3D"
    views = {("scene_00000", "485142"): (0, 1), ("scene_00001", "12"): (0,)}
    for (scene, room), positions in views.items():
        (base / scene / "2D_rendering" / room / "panorama" / "full").mkdir(parents=True, exist_ok=True)
        for cfg in ("full", "empty"):
            for pos in positions:
                xfov, yfov = math.radians(35.0 + pos), math.radians(22.0)
                K = ((w / 2) / math.tan(xfov), (h / 2) / math.tan(yfov), w / 2, h / 2)
                dist = 3.0 + pos
                z = plane_z(h, w, K, dist)
                raw = np.round(z * ray_norm(h, w, K) * 1000.0).astype(np.uint16)  # ray distance, mm
                valid = ~sky(h, w)
                raw[sky(h, w)] = 0
                v = base / scene / "2D_rendering" / room / "perspective" / cfg / str(pos)
                write_png(v / "depth.png", raw)
                pose = [1000.0, 2000.0, 1500.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, xfov, yfov, 1.0]
                (v / "camera_pose.txt").write_text(" ".join(f"{x:.9g}" for x in pose) + "\n")
                n_s3d = [NORMAL[0], -NORMAL[1], NORMAL[2]]  # camera frame with y up
                corners = [[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]]
                layout = {
                    "junctions": [{"ID": None, "coordinate": c, "isvisible": True} for c in corners],
                    "planes": [{"ID": 0, "visible_mask": [[0, 1, 2, 3]], "amodal_mask": [[0, 1, 2, 3]],
                                "normal": n_s3d, "offset": -dist * 1000.0, "type": "wall"}],
                }
                (v / "layout.json").write_text(json.dumps(layout))
                rgb = pattern_rgb(h, w, pos)
                write_rgb(v / "rgb_rawlight.png", rgb)
                if cfg == "full":
                    truth.add(f"{scene}/{room}/full", pos, z, valid, K, rgb)
    return truth


# -------------------------------------------------------------------------------------------------- Synthia
def write_synthia(root: Path, h: int = 12, w: int = 20) -> Truth:
    """``<root>/SYNTHIA-SEQS-*``: 2 sequences (Omni_B + Omni_F, and Omni_L), 3-channel uint16 depth in cm,
    sky raw 65535, a pixel at the 64000 threshold (invalid) and one just below (valid, 639.99 m)."""
    truth = Truth(root, True)
    root.mkdir(parents=True, exist_ok=True)
    (root / "SYNTHIA-SEQS-01-SUMMER.rar").write_bytes(b"Rar!")
    for seq, omnis, f in (("SYNTHIA-SEQS-01-SUMMER", ("Omni_F", "Omni_B"), 18.5), ("SYNTHIA-SEQS-02-NIGHT", ("Omni_L",), 17.0)):
        d = root / seq
        K = (f, f, 10.0, 6.0)
        (d / "CameraParams").mkdir(parents=True, exist_ok=True)
        (d / "CameraParams" / "intrinsics.txt").write_text(f"{f}\n\n10\n\n6\n\n0.8\n")
        for omni in omnis:
            for i in range(3):
                z = plane_z(h, w, K, 3.0 + i)
                raw = np.round(z * 100.0).astype(np.uint16)
                valid = ~sky(h, w)
                raw[sky(h, w)] = 65535
                raw[6, 3], valid[6, 3] = 64000, False
                raw[7, 3], valid[7, 3], z[7, 3] = 63999, True, 639.99
                z = np.where(valid, raw / 100.0, 0.0)  # quantised truth
                write_png(d / "Depth" / "Stereo_Left" / omni / f"{i:06d}.png", np.repeat(raw[..., None], 3, -1))
                rgb = pattern_rgb(h, w, i)
                write_rgb(d / "RGB" / "Stereo_Left" / omni / f"{i:06d}.png", rgb)
                (d / "CameraParams" / "Stereo_Left" / omni).mkdir(parents=True, exist_ok=True)
                (d / "CameraParams" / "Stereo_Left" / omni / f"{i:06d}.txt").write_text(" ".join(["1"] + ["0"] * 15))
                truth.add(f"{seq}/Stereo_Left/{omni}", i, z, valid, K, rgb)
    return truth


# ------------------------------------------------------------------------------------------------ TartanAir
def write_tartanair(root: Path, frames: int = 2) -> Truth:
    """``<root>/<env>/<level>/<Pxxx>/...`` at the native 640x480 (constant intrinsics); one environment
    unzipped with the doubled ``<env>/<env>/`` folder; sky 1e4 m, a pixel at 999.9 m (valid) and 1000 m."""
    h, w = 480, 640
    K = (320.0, 320.0, 320.0, 240.0)
    truth = Truth(root, True)
    for rel in ("abandonedfactory/Easy/P000", "abandonedfactory/Hard/P001", "amusement/amusement/Easy/P002"):
        t = root / rel
        for i in range(frames):
            z = plane_z(h, w, K, 3.0 + i).astype(np.float32)
            valid = ~sky(h, w)
            z[sky(h, w)] = 1.0e4
            z[100, 50], valid[100, 50] = 999.9, True
            z[100, 51], valid[100, 51] = 1000.0, False
            (t / "depth_left").mkdir(parents=True, exist_ok=True)
            np.save(t / "depth_left" / f"{i:06d}_left_depth.npy", z)
            rgb = pattern_rgb(h, w, i)
            write_rgb(t / "image_left" / f"{i:06d}_left.png", rgb)
            truth.add(rel, i, z.astype(np.float64), valid, K, rgb)
        (t / "pose_left.txt").write_text("\n".join("0 0 0 0 0 0 1" for _ in range(frames)) + "\n")
    return truth


# ------------------------------------------------------------------------------------------------- UrbanSyn
def write_urbansyn(root: Path, h: int = 16, w: int = 32) -> Truth:
    """``<root>/{rgb,depth,ss}/`` + ``camera_metadata.json``: EXR channel Y holding metres / 1e5, sky class 10
    in a 3-channel ss PNG; frame 3's depth is saved as ``depth_0003.exr.1``."""
    truth = Truth(root, False)
    f_mm, sw, sh = 20.0, 36.0, 18.0
    K = (f_mm / sw * w, f_mm / sh * h, w / 2, h / 2)
    meta = {"parameters": [{"Camera": {"focalLength_mm": f_mm, "sensorWidth_mm": sw, "sensorHeight_mm": sh}}]}
    root.mkdir(parents=True, exist_ok=True)
    (root / "camera_metadata.json").write_text(json.dumps(meta))
    for i in (1, 2, 3):
        z = plane_z(h, w, K, 3.0 + i)
        raw = (z / 1e5).astype(np.float32)
        raw[sky(h, w)] = 0.5  # 50 km: a real-looking value; only the ss map says sky
        valid = ~sky(h, w)
        ss = np.full((h, w), 7, np.uint8)
        ss[sky(h, w)] = 10
        ss[8, 9], valid[8, 9] = 10, False
        name = f"depth_{i:04d}.exr" + (".1" if i == 3 else "")
        write_exr(root / "depth" / name, raw, ["Y"])
        write_png(root / "ss" / f"ss_{i:04d}.png", np.repeat(ss[..., None], 3, -1))
        rgb = pattern_rgb(h, w, i)
        write_rgb(root / "rgb" / f"rgb_{i:04d}.png", rgb)
        truth.add("urbansyn", i, z, valid, K, rgb)
    return truth


# -------------------------------------------------------------------------------------------------- VKITTI2
def write_vkitti2(root: Path, merged: bool = True, h: int = 12, w: int = 36) -> Truth:
    """``<root>/Scene<NN>/<variation>/...`` (or the three unmerged archive folders): 2 variations x 2 cameras,
    3 frames each; uint16 cm depth, sky 65535, a pixel at 65500 (valid, 655 m) and 65501 (invalid)."""
    truth = Truth(root, True, rgb_exact=False)
    part = {k: root / (f"vkitti_2.0.3_{k}" if not merged else "") for k in ("rgb", "depth", "textgt")}
    for rel in ("Scene01/clone", "Scene02/fog"):
        rows = ["frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]"]
        for i in range(3):
            for c in (0, 1):
                K = (15.0 + 0.5 * c + 0.1 * i, 15.2 + 0.5 * c, 17.5, 5.5)
                rows.append(f"{i} {c} " + " ".join(f"{k:g}" for k in K))
                z = plane_z(h, w, K, 3.0 + i)
                raw = np.round(z * 100.0).astype(np.uint16)
                valid = ~sky(h, w)
                raw[sky(h, w)] = 65535
                raw[6, 30], valid[6, 30] = 65500, True
                raw[7, 30], valid[7, 30] = 65501, False
                z = np.where(valid, raw / 100.0, 0.0)
                write_png(part["depth"] / rel / "frames" / "depth" / f"Camera_{c}" / f"depth_{i:05d}.png", raw)
                rgb = pattern_rgb(h, w, i)
                write_rgb(part["rgb"] / rel / "frames" / "rgb" / f"Camera_{c}" / f"rgb_{i:05d}.jpg", rgb)
                truth.add(f"{rel}/Camera_{c}", i, z, valid, K, rgb)
        (part["textgt"] / rel).mkdir(parents=True, exist_ok=True)
        (part["textgt"] / rel / "intrinsic.txt").write_text("\n".join(rows) + "\n")
    truth.sequences = dict(sorted(truth.sequences.items()))
    return truth


WRITERS = {
    "mvs_synth": write_mvs_synth,
    "spring": write_spring,
    "structured3d": write_structured3d,
    "synthia": write_synthia,
    "tartanair": write_tartanair,
    "urbansyn": write_urbansyn,
    "vkitti2": write_vkitti2,
}
