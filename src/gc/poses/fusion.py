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
import torch
from tqdm.auto import tqdm

from ..geometry.points import depth_to_points

__all__ = ["FusedCloud", "auto_voxel_size", "depth_edges", "fuse_point_maps", "relative_jump", "voxel_downsample"]

log = logging.getLogger(__name__)

_BITS = 21
_OFF = 1 << (_BITS - 1)


def relative_jump(depth: np.ndarray, stride: int = 1) -> np.ndarray:
    """Float32 ``[ceil(H / stride), ceil(W / stride)]``: at every ``stride``-th pixel of ``depth [H, W]``, the
    largest relative depth jump ``|a - b| / min(a, b)`` to its four full-resolution neighbours, 0 where it or
    the neighbour is invalid (NaN, inf, <= 0). With ``stride=1``, ``relative_jump(d) > threshold`` is
    ``depth_edges(d, threshold, dilate=0)`` (the viewer's edge filter keeps these jumps at its kept pixels)."""
    H, W = depth.shape
    z = np.asarray(depth, np.float32)
    z = np.pad(np.where(np.isfinite(z) & (z > 0), z, np.nan), 1, constant_values=np.nan)  # [H + 2, W + 2]
    centre = z[1 : H + 1 : stride, 1 : W + 1 : stride]  # [h, w]
    out = np.zeros(centre.shape, np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        for dv, du in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            nb = z[1 + dv : H + 1 + dv : stride, 1 + du : W + 1 + du : stride]  # [h, w]
            np.fmax(out, np.abs(centre - nb) / np.minimum(centre, nb), out=out)  # NaN (invalid) pairs: no jump
    return out


def depth_edges(depth: np.ndarray, threshold: float = 0.05, dilate: int = 1) -> np.ndarray:
    """Bool ``[H, W]``: pixels next to a relative depth jump above ``threshold`` (:func:`relative_jump`), dilated
    ``dilate`` px."""
    edge = relative_jump(depth) > threshold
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
        Xc = depth_to_points(torch.from_numpy(z), torch.tensor(K[t])).numpy()  # [H, W, 3]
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
