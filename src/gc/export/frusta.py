"""Camera frusta: the pyramid from a pinhole camera's centre to its image corners, as wireframe segments.

Cameras are ``c2w [T, 4, 4]`` camera-to-world (OpenCV camera: x right, y down, z forward) with intrinsics
``K [T, 4] = (fx, fy, cx, cy)`` in pixels of an ``H x W`` image, pixel centres at integer coordinates (so
the image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["frustum_corners", "frustum_depth", "frustum_segments"]

_EDGES = np.array([(0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1)])  # apex, then 4 corners


def frustum_corners(c2w: np.ndarray, K: np.ndarray, height: int, width: int, depth: float) -> np.ndarray:
    """World points ``[T, 5, 3]``: the camera centre, then the image corners (top-left, top-right,
    bottom-right, bottom-left) pushed to ``depth`` along the optical axis."""
    c2w = np.asarray(c2w, np.float64).reshape(-1, 4, 4)
    T = c2w.shape[0]
    K = np.broadcast_to(np.asarray(K, np.float64).reshape(-1, 4), (T, 4))
    u = np.array([-0.5, width - 0.5, width - 0.5, -0.5])  # [4]
    v = np.array([-0.5, -0.5, height - 0.5, height - 0.5])  # [4]
    x = (u[None] - K[:, 2:3]) / K[:, 0:1] * depth  # [T, 4]
    y = (v[None] - K[:, 3:4]) / K[:, 1:2] * depth  # [T, 4]
    cam = np.concatenate([np.zeros((T, 1, 3)), np.stack([x, y, np.full_like(x, depth)], -1)], 1)  # [T, 5, 3]
    return cam @ c2w[:, :3, :3].transpose(0, 2, 1) + c2w[:, None, :3, 3]


def frustum_segments(c2w: np.ndarray, K: np.ndarray, height: int, width: int, depth: float) -> np.ndarray:
    """Wireframe ``[T, 8, 2, 3]``: four edges from the centre to the corners, then the image rectangle."""
    corners = frustum_corners(c2w, K, height, width, depth)  # [T, 5, 3]
    return corners[:, _EDGES]  # [T, 8, 2, 3]


def frustum_depth(points: np.ndarray, c2w: np.ndarray, fraction: float = 0.05) -> float:
    """A frustum size that reads well next to the cloud: ``fraction`` of the median distance from the
    cameras' mean centre to ``points [N, 3]``, at least ``fraction`` of the trajectory's extent (1.0 when
    both are zero)."""
    centres = np.asarray(c2w, np.float64).reshape(-1, 4, 4)[:, :3, 3]  # [T, 3]
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(1)]
    reach = float(np.median(np.linalg.norm(pts - centres.mean(0), axis=1))) if len(pts) else 0.0
    extent = float(np.linalg.norm(centres.max(0) - centres.min(0)))
    size = fraction * max(reach, extent)
    return size if size > 0 else 1.0
