"""Writers: COLMAP text models, camera-pose npz/JSON, PLY point clouds.

COLMAP (https://colmap.github.io/format.html): ``images.txt`` holds world-to-camera rotations as
``QW QX QY QZ`` and translations ``TX TY TZ``; ``cameras.txt`` uses ``PINHOLE fx fy cx cy``. COLMAP puts
the centre of the top-left pixel at ``(0.5, 0.5)`` while our intrinsics put it at ``(0, 0)``, so ``cx, cy``
are written ``+ 0.5``.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import roma
import torch

from ..export.ply import write_ply as export_ply

__all__ = ["write_colmap", "write_poses", "write_ply", "write_reconstruction", "colmap_quaternion", "COLMAP_PIXEL_OFFSET"]

COLMAP_PIXEL_OFFSET = 0.5  # COLMAP principal point = ours + 0.5 (pixel-centre convention)


def colmap_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Rotations ``[..., 3, 3]`` -> unit quaternions in COLMAP's order ``(qw, qx, qy, qz)`` ``[..., 4]``, ``qw >= 0``.

    ``roma`` returns ``(qx, qy, qz, qw)``; COLMAP's ``images.txt`` wants the scalar first.
    """
    q = roma.quat_xyzw_to_wxyz(roma.rotmat_to_unitquat(R))  # [..., 4]
    return torch.where(q[..., :1] < 0, -q, q)


def _w2c(c2w: np.ndarray) -> torch.Tensor:
    """World-to-camera ``[T, 4, 4]`` of rigid camera-to-world ``c2w [T, 4, 4]`` (``R^T``, ``-R^T t``)."""
    P = torch.from_numpy(c2w)
    return roma.Rigid(P[:, :3, :3], P[:, :3, 3]).inverse().to_homogeneous()


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_colmap(
    folder: str | Path,
    c2w: np.ndarray,
    K: np.ndarray,
    names: list[str],
    width: int,
    height: int,
    shared_camera: bool = True,
    points: np.ndarray | None = None,
    colors: np.ndarray | None = None,
) -> Path:
    """Write ``cameras.txt``, ``images.txt``, ``points3D.txt`` into ``folder`` (e.g. ``sparse/0``).

    ``c2w [T, 4, 4]`` camera-to-world (OpenCV camera), ``K [T, 4]`` pixels (our convention), ``names``:
    image file names. ``shared_camera`` writes one camera (frame 0's ``K``) instead of one per image.
    ``points [P, 3]`` with ``colors [P, 3]`` uint8 fill ``points3D.txt`` (with empty tracks); by default it
    is left empty (header only).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    T = len(names)
    c2w = np.asarray(c2w, np.float64)
    K = np.asarray(K, np.float64).reshape(-1, 4)
    if c2w.shape != (T, 4, 4) or K.shape[0] not in (1, T):
        raise ValueError(f"write_colmap: expected c2w [{T}, 4, 4] and K [{T}, 4], got {c2w.shape} and {K.shape}")
    K = np.broadcast_to(K, (T, 4))
    ncam = 1 if shared_camera else T
    lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {ncam}",
    ]
    for c in range(ncam):
        fx, fy, cx, cy = K[c]
        lines.append(f"{c + 1} PINHOLE {width} {height} {fx:.10g} {fy:.10g} {cx + COLMAP_PIXEL_OFFSET:.10g} "
                     f"{cy + COLMAP_PIXEL_OFFSET:.10g}")
    _atomic_write_text(folder / "cameras.txt", "\n".join(lines) + "\n")
    w2c = _w2c(c2w)  # [T, 4, 4]
    q = colmap_quaternion(w2c[:, :3, :3]).numpy()  # [T, 4] qw qx qy qz
    tr = w2c[:, :3, 3].numpy()
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {T}, mean observations per image: 0",
    ]
    for i in range(T):
        cam = 1 if shared_camera else i + 1
        vals = " ".join(f"{v + 0.0:.12g}" for v in (*q[i], *tr[i]))  # + 0.0: no "-0"
        lines.append(f"{i + 1} {vals} {cam} {names[i]}")
        lines.append("")  # no 2D points
    _atomic_write_text(folder / "images.txt", "\n".join(lines) + "\n")
    n = 0 if points is None else len(points)
    lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
        f"# Number of points: {n}, mean track length: 0",
    ]
    if n:
        cols = np.zeros((n, 3), np.uint8) if colors is None else np.asarray(colors, np.uint8)
        lines += [f"{k + 1} {p[0]:.7g} {p[1]:.7g} {p[2]:.7g} {c[0]} {c[1]} {c[2]} 0" for k, (p, c) in enumerate(zip(points, cols))]
    _atomic_write_text(folder / "points3D.txt", "\n".join(lines) + "\n")
    return folder


def write_poses(path_stem: str | Path, c2w: np.ndarray, K: np.ndarray, names: list[str], width: int, height: int,
                extra: dict | None = None) -> tuple[Path, Path]:
    """``<stem>.npz`` (``c2w``, ``w2c`` [T, 4, 4], ``K`` [T, 4], ``names``) and ``<stem>.json`` (same, lists)."""
    stem = Path(path_stem)
    c2w = np.asarray(c2w, np.float64)
    w2c = _w2c(c2w).numpy()
    K = np.broadcast_to(np.asarray(K, np.float64).reshape(-1, 4), (len(names), 4))
    arrays = {"c2w": c2w, "w2c": w2c, "K": np.array(K), "names": np.array(names), "image_size": np.array([height, width])}
    for k, v in (extra or {}).items():
        arrays[k] = np.asarray(v)
    npz = stem.with_suffix(".npz")
    tmp = npz.with_name(npz.stem + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(npz)
    doc = {
        "convention": "camera-to-world 4x4, OpenCV camera (x right, y down, z forward); K = fx, fy, cx, cy in "
                      "pixels with pixel centres at integer coordinates",
        "width": width,
        "height": height,
        "frames": [{"index": i, "name": names[i], "c2w": c2w[i].tolist(), "K": K[i].tolist()} for i in range(len(names))],
    }
    js = stem.with_suffix(".json")
    _atomic_write_text(js, json.dumps(doc, indent=1))
    return npz, js


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None, binary: bool = True) -> Path:
    """World-frame cloud ``points [N, 3]`` with optional ``colors [N, 3]`` uint8 (none: no colour properties),
    through :func:`gcrafter.export.write_ply`."""
    export_ply(path, points, colors, binary=binary, comment=None, omit_missing_colors=True)
    return Path(path)


def write_reconstruction(
    out: str | Path,
    c2w: np.ndarray,
    K: np.ndarray,
    frames: np.ndarray | None,
    cloud,
    shared_camera: bool,
    binary_ply: bool = True,
    write_images: bool = True,
    dynamic_ply: bool = True,
    colmap_points: bool = False,
    extra_poses: dict | None = None,
    image_size: tuple[int, int] | None = None,
) -> dict[str, str]:
    """Write the whole reconstruction under ``out``; returns ``{what: path}``. ``image_size = (H, W)`` is
    needed when there are no ``frames``; ``extra_poses`` are extra arrays for ``poses.npz``.

    Layout: ``sparse/0/{cameras,images,points3D}.txt`` (COLMAP), ``images/frame_%05d.png``, ``poses.npz``
    and ``poses.json`` (camera-to-world), ``points_static.ply`` (fused static cloud), and, when there are
    dynamic points, ``points_dynamic.npz`` (``points``, ``colors``, ``frame``) plus ``dynamic/frame_%05d.ply``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = c2w.shape[0]
    if frames is not None:
        H, W = frames.shape[1:3]
    elif image_size is not None:
        H, W = image_size
    else:
        raise ValueError("write_reconstruction: pass image_size=(H, W) when there are no frames")
    names = [f"frame_{t:05d}.png" for t in range(T)]
    paths: dict[str, str] = {}
    if write_images and frames is not None:
        img_dir = out / "images"
        img_dir.mkdir(exist_ok=True)
        for t in range(T):
            cv2.imwrite(str(img_dir / names[t]), cv2.cvtColor(frames[t], cv2.COLOR_RGB2BGR))
        paths["images"] = str(img_dir)
    pts = cloud.points if colmap_points else None
    cols = cloud.colors if colmap_points else None
    paths["colmap"] = str(write_colmap(out / "sparse" / "0", c2w, K, names, int(W), int(H), shared_camera, pts, cols))
    npz, js = write_poses(out / "poses", c2w, K, names, int(W), int(H), extra_poses)
    paths["poses_npz"], paths["poses_json"] = str(npz), str(js)
    paths["static_ply"] = str(write_ply(out / "points_static.ply", cloud.points, cloud.colors, binary_ply))
    if len(cloud.dynamic_points):
        dyn = out / "points_dynamic.npz"
        np.savez(dyn, points=cloud.dynamic_points, colors=cloud.dynamic_colors, frame=cloud.dynamic_frame, voxel=cloud.voxel)
        paths["dynamic_npz"] = str(dyn)
        if dynamic_ply:
            d = out / "dynamic"
            d.mkdir(exist_ok=True)
            for t in range(T):
                p, c = cloud.dynamic_at(t)
                write_ply(d / f"frame_{t:05d}.ply", p, c, binary_ply)
            paths["dynamic_ply"] = str(d)
    return paths
