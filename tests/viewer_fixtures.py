"""Tiny on-disk inputs of the viewer: a result npz (as gcrafter-infer writes it), its frames, a poses folder."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gcrafter.export import StreamingNpzWriter
from gcrafter.poses.fusion import fuse_point_maps
from gcrafter.poses.writers import write_reconstruction

RED, GREEN = (230, 30, 30), (30, 200, 60)
FOCAL = 40.0


def scene_depth(T: int, H: int, W: int) -> np.ndarray:
    """``[T, H, W]``: a wall at depth 4 with a box at depth 2 in the middle, sliding right by a pixel a frame."""
    z = np.full((T, H, W), 4.0, np.float32)
    for t in range(T):
        z[t, H // 3 : 2 * H // 3, W // 3 + t : W // 2 + t] = 2.0
    return z


def point_maps(T: int, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points ``[T, H, W, 3]`` of :func:`scene_depth` (focal ``FOCAL``, centred) and a mask with
    the last column invalid."""
    z = scene_depth(T, H, W)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    x = (u - (W - 1) / 2) / FOCAL * z
    y = (v - (H - 1) / 2) / FOCAL * z
    mask = np.ones((T, H, W), bool)
    mask[:, :, -1] = False
    return np.stack([x, y, z], -1), mask


def frames(T: int, H: int, W: int) -> np.ndarray:
    """RGB ``[T, H, W, 3]`` uint8: left half red, right half green."""
    rgb = np.empty((T, H, W, 3), np.uint8)
    rgb[:, :, : W // 2] = RED
    rgb[:, :, W // 2 :] = GREEN
    return rgb


def write_result(folder: Path, T: int = 4, H: int = 24, W: int = 32, intrinsics: bool = True) -> Path:
    """``folder/clip.npz`` in the gcrafter-infer format (float16 points, mask, intrinsics [T, 4])."""
    pts, mask = point_maps(T, H, W)
    path = folder / "clip.npz"
    with StreamingNpzWriter(path, T, H, W) as w:
        w.write(0, pts, mask)
        if intrinsics:
            w.add_array("intrinsics", np.tile(np.array([FOCAL, FOCAL, (W - 1) / 2, (H - 1) / 2], np.float32), (T, 1)))
    return path


def write_frames(folder: Path, T: int = 4, H: int = 24, W: int = 32) -> Path:
    """The clip's frames as PNGs in ``folder/frames``."""
    out = folder / "frames"
    out.mkdir(parents=True, exist_ok=True)
    for t, rgb in enumerate(frames(T, H, W)):
        cv2.imwrite(str(out / f"{t:04d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return out


def camera_path(T: int) -> np.ndarray:
    """``c2w [T, 4, 4]``: identity rotations, the camera moving 0.1 right per frame."""
    c2w = np.tile(np.eye(4), (T, 1, 1))
    c2w[:, 0, 3] = 0.1 * np.arange(T)
    return c2w


def write_poses(folder: Path, T: int = 4, H: int = 24, W: int = 32, dynamic: bool = True) -> Path:
    """A gcrafter-poses output folder (through its writer) for the clip, with the box as dynamic points."""
    c2w = camera_path(T)
    K = np.tile(np.array([FOCAL, FOCAL, (W - 1) / 2, (H - 1) / 2]), (T, 1))
    z = scene_depth(T, H, W)
    _, mask = point_maps(T, H, W)
    dyn = z < 3 if dynamic else None
    cloud = fuse_point_maps(z, mask, c2w, K, frames(T, H, W), dynamic=dyn, voxel=0.05, edge_threshold=0.0,
                            progress=False)
    out = folder / "poses"
    write_reconstruction(out, c2w, K, frames(T, H, W), cloud, shared_camera=True)
    return out
