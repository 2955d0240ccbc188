"""Tiny raw benchmark trees in each dataset's own on-disk format, made from an analytic scene.

The scene is a tilted plane seen by a pinhole camera: planar depth at image coordinates ``(u, v)`` is
``z = Z0 / (1 + A (u - cx) / fx + B (v - cy) / fy)``, so the exact point map is known everywhere. Each
writer returns what the test needs to predict the benchmark output (intrinsics, holes, frame counts).
Also: writers of benchmark GT clips and prediction files for the evaluator tests.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
from PIL import Image

from data_prep.benchmarks.formats import write_cam, write_dpt, write_pfm

Z0, A, B = 4.0, 0.3, -0.2


def plane_depth(u: np.ndarray, v: np.ndarray, K: tuple[float, float, float, float], z0: float = Z0) -> np.ndarray:
    """Planar depth of the analytic plane at image coordinates ``u, v`` (any shape, float64)."""
    fx, fy, cx, cy = K
    return z0 / (1.0 + A * (u - cx) / fx + B * (v - cy) / fy)


def grid(h: int, w: int, offset: float = 0.0, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(u, v)`` float64 ``[h, w]`` at ``offset + step * index``."""
    v, u = np.meshgrid(np.arange(h) * step + offset, np.arange(w) * step + offset, indexing="ij")
    return u, v


def unproject(depth: np.ndarray, K, u: np.ndarray | None = None, v: np.ndarray | None = None) -> np.ndarray:
    """Float64 points ``[h, w, 3]`` with integer pixel coordinates (or given ``u, v``)."""
    fx, fy, cx, cy = K
    if u is None:
        u, v = grid(*depth.shape)
    return np.stack([(u - cx) / fx * depth, (v - cy) / fy * depth, depth], axis=-1)


def rgb_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    """A smooth uint8 RGB image (compresses well, decodes exactly from PNG)."""
    u, v = grid(h, w)
    r = (u * 255 / max(w - 1, 1)).astype(np.uint8)
    g = (v * 255 / max(h - 1, 1)).astype(np.uint8)
    b = np.full((h, w), (seed * 40) % 256, np.uint8)
    return np.stack([r, g, b], axis=-1)


def save_png(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path)


def save_png16(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert arr.dtype == np.uint16
    assert cv2.imwrite(str(path), arr)


# ----------------------------------------------------------------------------------------------- Sintel
SINTEL_HOLE = (slice(100, 140), slice(300, 420))  # rows, cols flagged invalid in the mask PNG


def write_sintel(root: Path, seqs: dict[str, int], mask_folder: str = "invalid", h: int = 436, w: int = 1024) -> dict:
    """``training/{clean,depth,camdata_left,<mask_folder>}/<seq>/frame_%04d.*``; focal differs per frame."""
    Ks = {}
    for s_i, (seq, n) in enumerate(seqs.items()):
        for i in range(1, n + 1):
            K = (1000.0 + 50 * i + 10 * s_i, 990.0 + 50 * i, 511.5, 217.5)
            Ks[(seq, i)] = K
            u, v = grid(h, w)
            depth = plane_depth(u, v, K).astype(np.float32)
            depth[0:3, 0:5] = 0.0  # depth < 1e-5 -> invalid
            name = f"frame_{i:04d}"
            save_png(root / "training" / "clean" / seq / f"{name}.png", rgb_image(h, w, i))
            write_dpt(root / "training" / "depth" / seq / f"{name}.dpt", depth)
            M = np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]])
            write_cam(root / "training" / "camdata_left" / seq / f"{name}.cam", M)
            mask = np.zeros((h, w), np.uint8)
            mask[SINTEL_HOLE] = 255
            save_png(root / "training" / mask_folder / seq / f"{name}.png", mask)
    return {"K": Ks, "size": (h, w)}


# ------------------------------------------------------------------------------------------------ KITTI
KITTI_K = (721.5377, 721.5377, 609.5593, 172.854)


def write_kitti(root: Path, drives: dict[str, int], h: int = 375, w: int = 1242, eight_bit: tuple[str, ...] = ()) -> dict:
    """``data_depth_annotated/val/<drive>/...`` + ``raw_data/<date>/<drive>/image_02/data`` + calib.

    Depth is sparse (every 3rd row valid) in uint16 * 256; drives in ``eight_bit`` get a depth PNG whose
    maximum is <= 255, which the devkit reader rejects.
    """
    fx, fy, cx, cy = KITTI_K
    for drive, n in drives.items():
        date = drive[:10]
        calib = root / "raw_data" / date / "calib_cam_to_cam.txt"
        calib.parent.mkdir(parents=True, exist_ok=True)
        p = [fx, 0.0, cx, 44.85728, 0.0, fy, cy, 0.2163791, 0.0, 0.0, 1.0, 0.002745884]
        calib.write_text(
            "calib_time: 09-Jan-2012 13:57:47\n"
            "P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 "
            "1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
            "P_rect_02: " + " ".join(f"{x:.6e}" for x in p) + "\n"
            "R_rect_03: 1 0 0 0 1 0 0 0 1\n"
        )
        for i in range(n):
            name = f"{5 + i:010d}.png"
            u, v = grid(h, w)
            z = plane_depth(u, v, KITTI_K, z0=8.0 + i)
            png = np.round(z * 256).astype(np.uint16)
            png[1::3] = 0
            png[2::3] = 0
            if drive in eight_bit:
                png = np.minimum(png, 200).astype(np.uint16)
            save_png16(root / "data_depth_annotated" / "val" / drive / "proj_depth" / "groundtruth" / "image_02" / name, png)
            save_png(root / "raw_data" / date / drive / "image_02" / "data" / name, rgb_image(h, w, i))
    return {"K": KITTI_K, "size": (h, w)}


# ---------------------------------------------------------------------------------------------- ScanNet
SCANNET_M = np.array([[577.87, 0, 319.5, 0], [0, 577.87, 239.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def write_scannet(root: Path, scenes: dict[str, int]) -> dict:
    """``scans_test/<scene>/{color/<n>.jpg 1296x968, depth/<n>.png 640x480 mm, intrinsic/intrinsic_depth.txt}``."""
    K = (SCANNET_M[0, 0], SCANNET_M[1, 1], SCANNET_M[0, 2], SCANNET_M[1, 2])
    for scene, n in scenes.items():
        d = root / "scans_test" / scene
        (d / "intrinsic").mkdir(parents=True, exist_ok=True)
        np.savetxt(d / "intrinsic" / "intrinsic_depth.txt", SCANNET_M, fmt="%f")
        for i in range(n):
            (d / "color").mkdir(parents=True, exist_ok=True)
            Image.fromarray(rgb_image(968, 1296, i)).save(d / "color" / f"{i}.jpg", quality=90)
            u, v = grid(480, 640)
            mm = np.round(plane_depth(u, v, K, z0=2.0 + 0.1 * i) * 1000).astype(np.uint16)
            mm[200:220, 100:150] = 0
            save_png16(d / "depth" / f"{i}.png", mm)
    return {"K": K}


# ------------------------------------------------------------------------------------------ GMU Kitchens
GMU_K_FULL = (1048.0, 1051.0, 960.0, 529.0)
GMU_HOLE = (slice(100, 200), slice(300, 500))  # even-aligned, full resolution


def write_gmu(root: Path, scenes: dict[str, int]) -> dict:
    """``gmu_scene*/{Images/rgb_<n>.png, Depths/depth_<n>.png}`` at 1920x1080, depth in mm."""
    for scene, n in scenes.items():
        for i in range(1, n + 1):
            save_png(root / scene / "Images" / f"rgb_{i}.png", rgb_image(1080, 1920, i))
            u, v = grid(1080, 1920)
            mm = np.round(plane_depth(u, v, GMU_K_FULL, z0=2.0 + 0.1 * i) * 1000).astype(np.uint16)
            mm[GMU_HOLE] = 0
            save_png16(root / scene / "Depths" / f"depth_{i}.png", mm)
    return {"K": GMU_K_FULL}


# ----------------------------------------------------------------------------------------------- Monkaa
MONKAA_K = (1050.0, 1050.0, 479.5, 269.5)


def write_monkaa(root: Path, scenes: dict[str, int], h: int = 540, w: int = 960) -> dict:
    """``frames_cleanpass/<scene>/left/<n>.png`` + ``disparity/<scene>/left/<n>.pfm`` (disp = 1050 / z).

    Rows 0-19 are far (z = 2000, disp < 1: invalid); rows 20-39 at z = 200 (beyond every scene cap).
    """
    for scene, n in scenes.items():
        for i in range(n):
            name = f"{i:04d}"
            save_png(root / "frames_cleanpass" / scene / "left" / f"{name}.png", rgb_image(h, w, i))
            u, v = grid(h, w)
            z = plane_depth(u, v, MONKAA_K, z0=10.0 + i)
            z[0:20] = 2000.0
            z[20:40] = 200.0
            write_pfm(root / "disparity" / scene / "left" / f"{name}.pfm", (1050.0 / z).astype(np.float32))
    return {"K": MONKAA_K}


# ----------------------------------------------------------------------------------------------- DIODE
DIODE_K = (886.81, 927.06, 512.0, 384.0)
DIODE_BOX = (slice(300, 400), slice(400, 600))  # a box in front of the plane (depth * 0.5)
DIODE_HOLE = (slice(600, 650), slice(100, 200))  # no return (mask 0)


def write_diode(root: Path, images: dict[str, list[str]]) -> dict:
    """``val/<split>/scene_*/scan_*/<id>{.png,_depth.npy [768,1024,1],_depth_mask.npy}``."""
    paths = []
    for split, ids in images.items():
        for k, image_id in enumerate(ids):
            d = root / "val" / split / f"scene_{k:05d}" / f"scan_{k:05d}"
            d.mkdir(parents=True, exist_ok=True)
            save_png(d / f"{image_id}.png", rgb_image(768, 1024, k))
            u, v = grid(768, 1024)
            z = plane_depth(u, v, DIODE_K, z0=5.0 + k)
            z[DIODE_BOX] *= 0.5
            mask = np.ones((768, 1024), np.float32)
            mask[DIODE_HOLE] = 0.0
            z[DIODE_HOLE] = 0.0
            np.save(d / f"{image_id}_depth.npy", z.astype(np.float32)[..., None])
            np.save(d / f"{image_id}_depth_mask.npy", mask)
            paths.append(d / image_id)
    return {"K": DIODE_K, "paths": paths}


# ------------------------------------------------------------------------------ evaluator inputs
def write_gt_clip(bench: Path, seq: str, point_map: np.ndarray, valid: np.ndarray, start: int = 0) -> str:
    """One GT clip ``<seq>/<st>_<ed>_data.hdf5`` (+ an empty placeholder mp4); returns the filename_list line."""
    t = point_map.shape[0]
    stem = f"{seq}/{start:05d}_{start + t:05d}"
    (bench / seq).mkdir(parents=True, exist_ok=True)
    (bench / f"{stem}_rgb.mp4").write_bytes(b"")
    z = point_map[..., 2]
    disp = np.where(valid, 1.0 / np.maximum(z, 1e-5), 0.0)
    with h5py.File(bench / f"{stem}_data.hdf5", "w") as f:
        f.create_dataset("disparity", data=disp.astype(np.float16), chunks=(1,) + disp.shape[1:])
        f.create_dataset("valid_mask", data=valid.astype(bool), chunks=(1,) + valid.shape[1:])
        f.create_dataset("point_map", data=point_map.astype(np.float16), chunks=(1,) + point_map.shape[1:])
    return f"{stem}_rgb.mp4 {stem}_data.hdf5"


def write_filename_list(bench: Path, lines: list[str]) -> None:
    bench.mkdir(parents=True, exist_ok=True)
    (bench / "filename_list.txt").write_text("".join(line + "\n" for line in lines))


def write_prediction(pred: Path, video_rel: str, **arrays: np.ndarray) -> Path:
    """``<pred>/<video_rel without .mp4>.npz`` holding ``arrays`` (e.g. point_map + mask, or disparity)."""
    path = pred / (video_rel[:-4] + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def plane_clip(t: int = 2, h: int = 12, w: int = 16, K=(20.0, 20.0, 7.5, 5.5)) -> tuple[np.ndarray, np.ndarray]:
    """A small GT clip: plane point maps ``[t, h, w, 3]`` float32 with a few invalid pixels per frame."""
    u, v = grid(h, w)
    pts = np.stack([unproject(plane_depth(u, v, K, z0=3.0 + i), K) for i in range(t)]).astype(np.float32)
    valid = np.ones((t, h, w), bool)
    valid[:, 0, :3] = False
    return pts, valid
