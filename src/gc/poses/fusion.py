"""Fuse per-frame point maps into one world point cloud with the estimated poses.

Each frame's depth (times its depth scale) is back-projected with its intrinsics and moved to the world
with its camera-to-world pose, so the cloud agrees with the optimised cameras. Static pixels are fused
across frames into a voxel grid (mean position and colour per voxel); dynamic pixels (True in the dynamic
masks) are kept per frame for 4D playback. Pixels on depth discontinuities ("flying pixels") are dropped.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from tqdm.auto import tqdm

__all__ = ["FusedCloud", "depth_edges", "voxel_downsample", "auto_voxel_size", "fuse_point_maps"]

log = logging.getLogger(__name__)

_BITS = 21
_OFF = 1 << (_BITS - 1)


def depth_edges(depth: np.ndarray, threshold: float = 0.05, dilate: int = 1) -> np.ndarray:
    """Bool ``[H, W]``: pixels next to a relative depth jump above ``threshold`` (dilated ``dilate`` px)."""
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    edge = np.zeros(z.shape, bool)
    with np.errstate(invalid="ignore"):
        for a, b, sl_a, sl_b in (
            (z[:, 1:], z[:, :-1], (slice(None), slice(1, None)), (slice(None), slice(None, -1))),
            (z[1:, :], z[:-1, :], (slice(1, None), slice(None)), (slice(None, -1), slice(None))),
        ):
            jump = np.abs(a - b) > threshold * np.minimum(a, b)
            edge[sl_a] |= jump
            edge[sl_b] |= jump
    if dilate > 0:
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8)) > 0
    return edge


def auto_voxel_size(depth: np.ndarray, mask: np.ndarray, K: np.ndarray, pixels: float = 2.0) -> float:
    """Voxel edge covering about ``pixels`` pixels at the median valid depth."""
    z = float(np.median(depth[mask])) if mask.any() else 1.0
    f = float(np.mean(np.asarray(K)[..., :2]))
    return pixels * z / max(f, 1e-9)


def _keys(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Packed int64 voxel keys ``[N]`` and an in-range mask ``[N]``."""
    idx = np.floor(points / voxel).astype(np.int64)
    ok = (np.abs(idx) < _OFF - 1).all(1)
    idx = idx + _OFF
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2], ok


def _reduce(keys: np.ndarray, psum: np.ndarray, csum: np.ndarray, cnt: np.ndarray):
    uniq, inv = np.unique(keys, return_inverse=True)
    n = len(uniq)
    ps = np.stack([np.bincount(inv, psum[:, k], n) for k in range(3)], 1)
    cs = np.stack([np.bincount(inv, csum[:, k], n) for k in range(3)], 1)
    return uniq, ps, cs, np.bincount(inv, cnt, n)


class _VoxelAccumulator:
    """Running per-voxel sums of positions and colours (bounded memory over many frames)."""

    def __init__(self, voxel: float):
        self.voxel = voxel
        self.keys = np.zeros(0, np.int64)
        self.psum = np.zeros((0, 3))
        self.csum = np.zeros((0, 3))
        self.cnt = np.zeros(0)
        self.dropped = 0

    def add(self, points: np.ndarray, colors: np.ndarray) -> None:
        if len(points) == 0:
            return
        k, ok = _keys(points, self.voxel)
        self.dropped += int((~ok).sum())
        k, p, c = k[ok], points[ok].astype(np.float64), colors[ok].astype(np.float64)
        self.keys, self.psum, self.csum, self.cnt = _reduce(
            np.concatenate([self.keys, k]), np.concatenate([self.psum, p]), np.concatenate([self.csum, c]),
            np.concatenate([self.cnt, np.ones(len(k))]),
        )

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.cnt[:, None].clip(min=1)
        return (self.psum / n).astype(np.float32), np.clip(self.csum / n + 0.5, 0, 255).astype(np.uint8)


def voxel_downsample(points: np.ndarray, colors: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean position ``[M, 3]`` and colour ``[M, 3]`` uint8 of the points in each ``voxel``-sized cell."""
    acc = _VoxelAccumulator(voxel)
    acc.add(np.asarray(points, np.float64).reshape(-1, 3), np.asarray(colors).reshape(-1, 3))
    return acc.result()


@dataclass
class FusedCloud:
    """Static cloud ``points [P, 3]``/``colors [P, 3]``; dynamic points per frame (concatenated, with
    ``dynamic_frame [Q]`` the frame of each); ``voxel`` edge length used."""

    points: np.ndarray
    colors: np.ndarray
    dynamic_points: np.ndarray
    dynamic_colors: np.ndarray
    dynamic_frame: np.ndarray
    voxel: float

    def dynamic_at(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        sel = self.dynamic_frame == t
        return self.dynamic_points[sel], self.dynamic_colors[sel]


def fuse_point_maps(
    depth: np.ndarray,
    mask: np.ndarray,
    c2w: np.ndarray,
    K: np.ndarray,
    frames: np.ndarray,
    dynamic: np.ndarray | None = None,
    depth_scale: np.ndarray | None = None,
    voxel: float | None = None,
    stride: int = 1,
    edge_threshold: float = 0.05,
    progress: bool = True,
) -> FusedCloud:
    """World point cloud from ``depth [T, H, W]`` (valid where ``mask``) with poses ``c2w [T, 4, 4]``.

    ``K [T, 4]`` pixels; ``frames [T, H, W, 3]`` uint8 colours; ``dynamic [T, H, W]`` True on moving
    objects; ``depth_scale [T]`` from the optimiser; ``voxel`` (world units, None = about two pixels at the
    median depth); every ``stride``-th frame feeds the static cloud (dynamic points use every frame).
    """
    T, H, W = depth.shape
    K = np.broadcast_to(np.asarray(K, np.float64).reshape(-1, 4), (T, 4))
    s = np.ones(T) if depth_scale is None else np.asarray(depth_scale, np.float64)
    if voxel is None or voxel <= 0:
        voxel = auto_voxel_size(depth, mask, K)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    static = _VoxelAccumulator(voxel)
    dyn_p, dyn_c, dyn_f = [], [], []
    for t in tqdm(range(T), desc="fusing", unit="frame", disable=not progress):
        use_static = t % max(stride, 1) == 0
        has_dyn = dynamic is not None and dynamic[t].any()
        if not (use_static or has_dyn):
            continue
        z = depth[t].astype(np.float64) * s[t]
        ok = mask[t] & np.isfinite(z) & (z > 0)
        if edge_threshold > 0:
            ok &= ~depth_edges(depth[t], edge_threshold)
        fx, fy, cx, cy = K[t]
        Xc = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], -1)  # [H, W, 3]
        Xw = Xc @ c2w[t][:3, :3].T + c2w[t][:3, 3]
        dyn_t = dynamic[t] if dynamic is not None else np.zeros((H, W), bool)
        if use_static:
            sel = ok & ~dyn_t
            static.add(Xw[sel], frames[t][sel])
        if has_dyn:
            sel = ok & dyn_t
            p, c = voxel_downsample(Xw[sel], frames[t][sel], voxel) if sel.any() else (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
            dyn_p.append(p)
            dyn_c.append(c)
            dyn_f.append(np.full(len(p), t, np.int32))
    if static.dropped:
        log.warning("fusion: %d points beyond the voxel grid range were dropped", static.dropped)
    pts, cols = static.result()
    cat = (lambda xs, shape, dt: np.concatenate(xs) if xs else np.zeros(shape, dt))  # noqa: E731
    return FusedCloud(pts, cols, cat(dyn_p, (0, 3), np.float32), cat(dyn_c, (0, 3), np.uint8),
                      cat(dyn_f, (0,), np.int32), float(voxel))
