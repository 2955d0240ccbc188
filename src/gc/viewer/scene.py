"""What the viewer draws, as plain arrays: subsampled per-frame clouds, their colours, filters, cameras.

Point maps are in their camera frame (OpenCV: x right, y down, z forward), as ``gcrafter-infer`` writes them;
cameras are ``c2w [T, 4, 4]`` with intrinsics ``K [T, 4] = (fx, fy, cx, cy)`` in pixels of the point map,
as ``gcrafter-poses`` writes them. Nothing here knows about the server.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..export.disparity_video import colorize_disparity, disparity_range
from ..export.frusta import frustum_depth
from ..geometry.cameras import focal_to_fov
from ..geometry.points import depth_to_points
from ..poses.fusion import depth_edges, relative_jump

__all__ = [
    "FrameClouds",
    "PoseScene",
    "camera_fov",
    "default_point_size",
    "depth_colors",
    "even_subset",
    "frame_points",
    "frustum_scale",
    "grid_stride",
    "relative_jump",
    "thumbnail",
    "thumbnail_size",
    "to_world",
    "viewer_frustum_size",
    "world_points",
]


@dataclass
class FrameClouds:
    """Per-frame point maps kept on a grid every ``stride`` pixels of the ``full_size = (H, W)`` maps:
    ``points [T, h, w, 3]`` float32 (camera frame), ``mask [T, h, w]`` bool, ``colors [T, h, w, 3]`` uint8,
    ``images [T, th, tw, 3]`` uint8 (the frames, small, for the camera frusta) and ``jump [T, h, w]`` float16
    (:func:`relative_jump` of the full-resolution depth at the kept pixels; None: computed on the grid)."""

    points: np.ndarray
    mask: np.ndarray
    colors: np.ndarray
    images: np.ndarray
    stride: int
    full_size: tuple[int, int]
    jump: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.points.shape[0])

    @property
    def nbytes(self) -> int:
        arrays = (self.points, self.mask, self.colors, self.images, self.jump)
        return sum(a.nbytes for a in arrays if a is not None)

    def valid(self, t: int) -> np.ndarray:
        """Bool ``[h, w]``: the kept points of frame ``t`` that are in the mask, finite and in front (z > 0)."""
        pts = self.points[t]
        return self.mask[t] & np.isfinite(pts).all(-1) & (pts[..., 2] > 0)

    @property
    def reference_frame(self) -> int:
        """The first frame with a valid point (0 when none has one): sizes and the first view derive from it."""
        return next((t for t in range(self.num_frames) if self.valid(t).any()), 0)


@dataclass
class PoseScene:
    """The output of ``gcrafter-poses``, bounded: cameras ``c2w [T, 4, 4]``, ``K [T, 4]`` for
    ``image_size = (H, W)``, ``depth_scale [T]``; the fused static cloud ``static_points [P, 3]`` float32 /
    ``static_colors [P, 3]`` uint8; dynamic points ``dynamic_points [Q, 3]`` / ``dynamic_colors [Q, 3]``
    sorted by frame, those of frame ``t`` at ``[dynamic_start[t], dynamic_start[t + 1])``."""

    c2w: np.ndarray
    K: np.ndarray
    image_size: tuple[int, int]
    depth_scale: np.ndarray
    static_points: np.ndarray
    static_colors: np.ndarray
    dynamic_points: np.ndarray
    dynamic_colors: np.ndarray
    dynamic_start: np.ndarray

    def dynamic_at(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = int(self.dynamic_start[t]), int(self.dynamic_start[t + 1])
        return self.dynamic_points[a:b], self.dynamic_colors[a:b]


def grid_stride(num_frames: int, height: int, width: int, max_points: int) -> int:
    """The smallest pixel stride ``s`` whose grid keeps at most ``max_points`` over all frames
    (``T * ceil(H / s) * ceil(W / s)``)."""
    if max_points < num_frames:
        raise ValueError(f"max_points {max_points} is below one point per frame ({num_frames} frames)")
    s = max(1, math.floor(math.sqrt(num_frames * height * width / max_points)))
    while num_frames * math.ceil(height / s) * math.ceil(width / s) > max_points:
        s += 1
    return s


def even_subset(n: int, max_count: int) -> np.ndarray:
    """Indices ``[min(n, max_count)]`` spread evenly over ``range(n)`` (deterministic, in order)."""
    if n <= max_count:
        return np.arange(n)
    return np.linspace(0, n - 1, max_count).round().astype(np.int64)


def depth_colors(depth: np.ndarray, mask: np.ndarray, out: np.ndarray | None = None, chunk: int = 16) -> np.ndarray:
    """Colours ``[T, h, w, 3]`` uint8 for ``depth [T, h, w]`` without a video: the disparity colour map of
    ``gcrafter-infer``'s disparity video (inferno over the clip's robust disparity range). Written into
    ``out`` chunk by chunk when given."""
    T = depth.shape[0]
    out = np.empty((*depth.shape, 3), np.uint8) if out is None else out

    def chunks():
        for a in range(0, T, chunk):
            z = torch.from_numpy(np.asarray(depth[a : a + chunk], np.float32))
            m = torch.from_numpy(np.asarray(mask[a : a + chunk], bool))
            yield a, torch.where(m, z, z[m].median() if m.any() else torch.ones(())), m

    dmin, dmax = disparity_range(z for _, z, _ in chunks())
    for a, z, m in chunks():
        out[a : a + z.shape[0]] = colorize_disparity(z, m, dmin, dmax)
    return out


def _frame_keep(clouds: FrameClouds, t: int, stride: int, edge_threshold: float, far_percentile: float) -> np.ndarray:
    """Bool ``[h', w']`` over every ``stride``-th kept point of frame ``t``: what :func:`frame_points` draws."""
    pts = np.asarray(clouds.points[t, ::stride, ::stride], np.float32)  # [h', w', 3]
    z = pts[..., 2]
    keep = clouds.mask[t, ::stride, ::stride] & np.isfinite(pts).all(-1) & (z > 0)
    if edge_threshold > 0 and clouds.jump is not None:
        keep &= ~(clouds.jump[t, ::stride, ::stride] > edge_threshold)
    elif edge_threshold > 0:
        keep &= ~depth_edges(np.where(keep, z, np.nan), edge_threshold, dilate=0)
    if far_percentile < 100 and keep.any():
        keep &= z <= np.percentile(z[keep], far_percentile)
    return keep


def frame_points(
    clouds: FrameClouds,
    t: int,
    stride: int = 1,
    edge_threshold: float = 0.0,
    far_percentile: float = 100.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The points ``[N, 3]`` float32 and colours ``[N, 3]`` uint8 of frame ``t`` to draw: every ``stride``-th
    point of the kept grid, valid and finite, without the pixels next to a relative depth jump above
    ``edge_threshold`` (0: off; flying points between foreground and background) and without those farther
    than the ``far_percentile`` of the frame's depths (100: off). Jumps are between neighbouring pixels of
    the full-resolution map (``clouds.jump``), so the filter does not depend on the load-time stride."""
    keep = _frame_keep(clouds, t, stride, edge_threshold, far_percentile)
    pts = np.asarray(clouds.points[t, ::stride, ::stride], np.float32)[keep]
    return pts, clouds.colors[t, ::stride, ::stride][keep]


def world_points(
    clouds: FrameClouds,
    poses: PoseScene,
    t: int,
    stride: int = 1,
    edge_threshold: float = 0.0,
    far_percentile: float = 100.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The points of :func:`frame_points` placed in the world of ``poses`` as ``gcrafter-poses`` places its
    clouds (:func:`gcrafter.poses.fusion.fuse_point_maps`): the depth times ``depth_scale[t]``, back-projected
    with the estimated ``K[t]`` (not the point map's own ``x, y``, which ``--optimize-focal`` corrects), moved
    by ``c2w[t]``. Returns ``(points [N, 3] float32, colours [N, 3] uint8)``."""
    keep = _frame_keep(clouds, t, stride, edge_threshold, far_percentile)
    step = clouds.stride * stride  # full-resolution pixels between two drawn points
    z = torch.from_numpy(np.asarray(clouds.points[t, ::stride, ::stride, 2], np.float64))  # [h', w']
    K_grid = torch.tensor(np.asarray(poses.K, np.float64).reshape(-1, 4)[t]) / step  # pixel (i, j) = (i, j) * step
    cam = depth_to_points(torch.where(torch.from_numpy(keep), z, 1.0), K_grid).numpy()[keep]  # [N, 3]
    return to_world(cam, poses.c2w[t], float(poses.depth_scale[t])), clouds.colors[t, ::stride, ::stride][keep]


def to_world(points: np.ndarray, c2w: np.ndarray, depth_scale: float = 1.0) -> np.ndarray:
    """Camera-frame ``points [N, 3]`` (times ``depth_scale``) to the world with ``c2w [4, 4]``."""
    c2w = np.asarray(c2w, np.float32)
    return (np.asarray(points, np.float32) * np.float32(depth_scale)) @ c2w[:3, :3].T + c2w[:3, 3]


def camera_fov(K: np.ndarray, height: int, width: int) -> tuple[np.ndarray, float]:
    """Vertical fields of view ``[T]`` (radians) of ``K [T, 4]`` and the image aspect ``W / H``."""
    K = np.asarray(K, np.float64).reshape(-1, 4)
    return focal_to_fov(torch.from_numpy(K[:, 1]), height).numpy(), width / height


def default_point_size(clouds: FrameClouds, K: np.ndarray | None = None) -> float:
    """The footprint of one kept grid cell at the median depth of the first frame with points (scene units,
    :attr:`FrameClouds.reference_frame`): points then tile the surface without gaps. The pixel pitch comes
    from ``K [T, 4]``, else from the point map's ``x / z``."""
    t = clouds.reference_frame
    pts = np.asarray(clouds.points[t], np.float32)
    ok = clouds.valid(t)
    if not ok.any():
        return 0.01
    z = float(np.median(pts[..., 2][ok]))
    if K is not None:
        K = np.asarray(K).reshape(-1, 4)
        pitch = 1.0 / float(K[min(t, len(K) - 1), 0])
    else:
        u = pts[..., 0][ok] / pts[..., 2][ok]
        pitch = float(np.percentile(u, 95) - np.percentile(u, 5)) / (0.9 * clouds.full_size[1])
    return max(clouds.stride * pitch * z, 1e-6)


def frustum_scale(depth: float, fov: float, aspect: float) -> float:
    """viser's ``add_camera_frustum(scale=...)`` that draws a frustum ``depth`` deep (scene units) for a vertical
    ``fov`` (radians) and ``aspect`` (W / H): viser sizes a frustum to a fixed volume, its depth being
    ``scale / cbrt(tan(fov / 2)^2 * aspect / 3)``, so frusta of one depth match the GLB export's."""
    return float(depth) * float(np.cbrt(np.tan(float(fov) / 2.0) ** 2 * float(aspect) / 3.0))


def viewer_frustum_size(clouds: FrameClouds, c2w: np.ndarray | None = None) -> float:
    """Frustum depth for the viewer: :func:`gcrafter.export.frustum_depth` of the points of the first frame
    with points."""
    pts, _ = frame_points(clouds, clouds.reference_frame, stride=max(1, clouds.points.shape[1] // 64))
    return frustum_depth(pts, np.eye(4)[None] if c2w is None else c2w)


def thumbnail_size(height: int, width: int, max_side: int = 256) -> tuple[int, int]:
    """``(h, w)`` of :func:`thumbnail` for an ``height x width`` image."""
    s = max_side / max(height, width)
    if s >= 1:
        return height, width
    return max(1, round(height * s)), max(1, round(width * s))


def thumbnail(rgb: np.ndarray, max_side: int = 256) -> np.ndarray:
    """``rgb [H, W, 3]`` uint8 shrunk (area) so that its longer side is at most ``max_side``."""
    h, w = thumbnail_size(rgb.shape[0], rgb.shape[1], max_side)
    if (h, w) == rgb.shape[:2]:
        return np.ascontiguousarray(rgb)
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
