"""Analytic depth scenes with exact normals, for measuring what resampling and the shard codec do to targets.

A scene is rendered for any camera ``K = (fx, fy, cx, cy)`` and size, so the exact target of a resized and
cropped frame is the scene rendered with the cropped intrinsics. Scenes (OpenCV camera, metres):

- ``plane_45`` / ``plane_60``: one plane whose normal is 45 / 60 degrees off the optical axis (its horizon
  outside the view);
- ``sphere``: a sphere in front of a slanted wall, the top of the view sky (invalid);
- ``step``: two slanted planes side by side, 2 m and 3.2 m away, split along a slightly tilted line.

:func:`render` gives planar depth ``[h, w]`` (0 = invalid), a surface label ``[h, w]`` (0 = invalid) and
unit normals ``[h, w, 3]`` facing the camera. :func:`edge_band`, :func:`flying_pixels` and
:func:`normal_error_deg` are the measurements built on them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from gcrafter.geometry import depth_to_points, points_to_normals

__all__ = ["SCENES", "edge_band", "flying_pixels", "normal_error_deg", "render", "scene_camera"]

SCENES = ("plane_45", "plane_60", "sphere", "step")


def scene_camera(height: int, width: int, hfov_deg: float = 80.0) -> np.ndarray:
    """``K [4]`` float64 of a centred pinhole camera with horizontal field of view ``hfov_deg``."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([f, f, (width - 1) / 2.0, (height - 1) / 2.0])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def _tilted(deg: float, azimuth_deg: float) -> np.ndarray:
    """A unit normal ``deg`` off the -z axis (facing the camera), tilted towards ``azimuth_deg`` in the image."""
    t, a = math.radians(deg), math.radians(azimuth_deg)
    return _unit([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), -math.cos(t)])


def _rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """``[h, w, 3]`` rays with z = 1 through the pixel centres."""
    fx, fy, cx, cy = (float(k) for k in K)
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    return np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)  # [h, w, 3]


def _plane(rays: np.ndarray, n: np.ndarray, point) -> tuple[np.ndarray, np.ndarray]:
    """Depth ``[h, w]`` (inf where the ray misses it or hits behind) and normals of the plane through ``point``."""
    denom = rays @ n  # [h, w]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.float64(n @ np.asarray(point, np.float64)) / denom
    z = np.where(np.isfinite(z) & (z > 0), z, np.inf)
    return z, np.broadcast_to(n, rays.shape)


def _sphere(rays: np.ndarray, centre, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Depth ``[h, w]`` of the near intersection (inf on a miss) and outward normals ``[h, w, 3]``."""
    c = np.asarray(centre, np.float64)
    a = (rays * rays).sum(-1)
    b = rays @ c
    disc = b * b - a * (c @ c - radius * radius)
    with np.errstate(invalid="ignore"):
        z = (b - np.sqrt(disc)) / a  # ray parameter = planar z, since the rays have z = 1
    z = np.where((disc >= 0) & (z > 0), z, np.inf)
    pts = rays * np.where(np.isfinite(z), z, 0.0)[..., None]
    return z, (pts - c) / radius


def render(scene: str, K, height: int, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(depth [h, w] float64, label [h, w] int, normals [h, w, 3])`` of ``scene`` seen with ``K``."""
    K = np.asarray(K, np.float64).reshape(4)
    rays = _rays(K, height, width)
    if scene in ("plane_45", "plane_60"):
        n = _tilted(45.0, 20.0) if scene == "plane_45" else _tilted(60.0, 260.0)
        z, normal = _plane(rays, n, [0.0, 0.0, 3.0])
        label = np.isfinite(z).astype(np.int64)
    elif scene == "sphere":
        zs, ns = _sphere(rays, [0.25, 0.1, 3.0], 1.0)
        zw, nw = _plane(rays, _tilted(25.0, 60.0), [0.0, 0.0, 6.0])
        hit = np.isfinite(zs)
        z = np.where(hit, zs, zw)
        normal = np.where(hit[..., None], ns, nw)
        label = np.where(hit, 1, 2)
        label[~hit & (rays[..., 1] < -0.3)] = 0  # sky above the wall
    elif scene == "step":
        za, na = _plane(rays, _tilted(30.0, 10.0), [0.0, 0.0, 2.0])
        zb, nb = _plane(rays, _tilted(20.0, 250.0), [0.0, 0.0, 3.2])
        left = rays[..., 0] < 0.05 + 0.08 * rays[..., 1]  # the edge: a slightly tilted line in the image
        z = np.where(left, za, zb)
        normal = np.where(left[..., None], na, nb)
        label = np.where(left, 1, 2)
    else:
        raise ValueError(f"unknown analytic scene {scene!r}; expected one of {SCENES}")
    label = np.where(np.isfinite(z), label, 0)
    depth = np.where(label > 0, z, 0.0)
    normal = np.where((label > 0)[..., None], normal, 0.0)
    normal = np.where(((normal * rays).sum(-1) > 0)[..., None], -normal, normal)  # facing the camera
    return depth, label, normal


def edge_band(label: np.ndarray, radius: int) -> np.ndarray:
    """Pixels ``[h, w]`` (bool) within ``radius`` of another label (incl. invalid) or of the image border."""
    k = 2 * radius + 1
    kernel = np.ones((k, k), np.uint8)
    lab = label.astype(np.float32)
    lo = cv2.erode(lab, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=-1.0)
    hi = cv2.dilate(lab, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1e9)
    return lo != hi


def flying_pixels(depth: np.ndarray, scene: str, K, radius: int = 2, tol: float = 5e-3,
                  supersample: int = 5) -> np.ndarray:
    """Pixels ``[h, w]`` (bool) of ``depth`` (seen with ``K``) that lie strictly between the sides of a
    discontinuity of ``scene``.

    Each surface visible within ``radius`` pixels spans ``[min, max]`` of its true depth there (from a render
    ``supersample`` (odd) times finer, widened by ``tol`` relative); a valid depth that falls in no surface's span
    yet between the nearest and the farthest of them is a flying pixel (a blend across the edge).
    """
    h, w = depth.shape
    s = int(supersample)
    fx, fy, cx, cy = (float(k) for k in np.asarray(K, np.float64).reshape(4))
    K_fine = [fx * s, fy * s, (cx + 0.5) * s - 0.5, (cy + 0.5) * s - 0.5]
    fine, label, _ = render(scene, K_fine, h * s, w * s)
    k = 2 * radius * s + s
    kernel = np.ones((k, k), np.uint8)
    centre = slice(s // 2, None, s)  # the fine pixel at (or next to) each output pixel's centre
    valid = depth > 0
    inside = np.zeros(depth.shape, bool)
    lo_all = np.full(depth.shape, np.inf)
    hi_all = np.zeros(depth.shape)
    for lab in np.unique(label[label > 0]):
        mine = label == lab
        lo = cv2.erode(np.where(mine, fine, np.inf).astype(np.float32), kernel)[centre, centre].astype(np.float64)
        hi = cv2.dilate(np.where(mine, fine, 0.0).astype(np.float32), kernel)[centre, centre].astype(np.float64)
        present = hi > 0
        inside |= present & (depth >= lo * (1 - tol)) & (depth <= hi * (1 + tol))
        lo_all = np.where(present, np.minimum(lo_all, lo), lo_all)
        hi_all = np.where(present, np.maximum(hi_all, hi), hi_all)
    return valid & ~inside & (depth > lo_all) & (depth < hi_all)


def normal_error_deg(depth: np.ndarray, K, true_normals: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Angles (degrees) between the normals of ``depth [h, w]`` (``K``, float64 maths) and ``true_normals``
    at the pixels ``where`` (bool ``[h, w]``) that also have a valid computed normal; a 1-D array."""
    d = torch.as_tensor(np.asarray(depth, np.float64))
    points = depth_to_points(d, torch.as_tensor(np.asarray(K, np.float64)))  # [h, w, 3]
    n, ok = points_to_normals(points, d > 0)  # [h, w, 3], [h, w]
    sel = torch.as_tensor(where) & ok
    cos = (n[sel] * torch.as_tensor(true_normals)[sel]).sum(-1).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos)).numpy()
