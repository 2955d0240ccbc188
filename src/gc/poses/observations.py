"""Windowed observations: track positions with depth sampled from the predicted point maps.

Each row of an ``Observations`` is one track inside one window: ``L`` slots (the longest window) holding
the frame index, pixel position, sampled depth and validity. Cross-frame constraints join the slots of a row.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from .tracks import Tracks

__all__ = ["Observations", "sample_depth", "build_observations"]

log = logging.getLogger(__name__)


@dataclass
class Observations:
    """``frame [M, L]`` long, ``uv [M, L, 2]`` pixels, ``z [M, L]`` depth, ``valid [M, L]`` bool."""

    frame: torch.Tensor
    uv: torch.Tensor
    z: torch.Tensor
    valid: torch.Tensor
    num_frames: int

    @property
    def num_rows(self) -> int:
        return int(self.frame.shape[0])

    def frames_observed(self) -> torch.Tensor:
        """Bool ``[T]``: frames with at least one valid observation."""
        seen = torch.zeros(self.num_frames, dtype=torch.bool)
        seen[self.frame[self.valid]] = True
        return seen

    def num_pairs(self) -> int:
        n = self.valid.sum(1)
        return int((n * (n - 1)).sum())


def sample_depth(
    depth: torch.Tensor, valid: torch.Tensor, frame: torch.Tensor, uv: torch.Tensor, edge_threshold: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear depth at sub-pixel positions, valid only where all four neighbours are valid.

    ``depth [T, H, W]``, ``valid [T, H, W]`` bool, ``frame [...]`` long, ``uv [..., 2]`` pixels. A sample is
    also rejected when its neighbours' depths differ by more than ``edge_threshold`` (relative): bilinear
    depth across an occlusion edge lies in empty space. Returns ``(z [...], ok [...])``.
    """
    T, H, W = depth.shape
    x, y = uv[..., 0], uv[..., 1]
    finite = torch.isfinite(x) & torch.isfinite(y)
    x = torch.where(finite, x, torch.zeros_like(x))
    y = torch.where(finite, y, torch.zeros_like(y))
    inside = finite & (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    x0 = x.floor().clamp(0, max(W - 2, 0)).long()
    y0 = y.floor().clamp(0, max(H - 2, 0)).long()
    x1, y1 = (x0 + 1).clamp_max(W - 1), (y0 + 1).clamp_max(H - 1)
    ax, ay = (x - x0).to(depth.dtype), (y - y0).to(depth.dtype)
    f = frame.clamp(0, T - 1)
    d = torch.stack([depth[f, y0, x0], depth[f, y0, x1], depth[f, y1, x0], depth[f, y1, x1]], -1)  # [..., 4]
    m = torch.stack([valid[f, y0, x0], valid[f, y0, x1], valid[f, y1, x0], valid[f, y1, x1]], -1)
    wts = torch.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], -1)
    z = (d * wts).sum(-1)
    ok = inside & m.all(-1) & (d > 0).all(-1) & torch.isfinite(d).all(-1)
    dmax, dmin = d.amax(-1), d.amin(-1).clamp_min(1e-12)
    ok &= dmax / dmin <= 1.0 + edge_threshold
    return torch.where(ok, z, torch.zeros_like(z)), ok


def build_observations(
    tracks: Tracks,
    windows: list[tuple[int, int]],
    depth: torch.Tensor,
    valid: torch.Tensor,
    edge_threshold: float = 0.1,
    max_tracks_per_window: int | None = None,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
) -> Observations:
    """Rows of windowed observations from ``tracks`` with depth from ``depth [T, H, W]``.

    A windowed track (``window >= 0``) gives one row for its window; a whole-clip track (``window == -1``)
    gives one row per window in which it is seen at least twice. Rows with fewer than two valid (visible and
    depth-valid) slots are dropped. ``max_tracks_per_window`` keeps a random subset per window.
    """
    T = depth.shape[0]
    if tracks.num_frames != T:
        raise ValueError(f"tracks cover {tracks.num_frames} frames but the point map has {T}")
    L = max(e - s for s, e in windows)
    rng = np.random.default_rng(seed)
    rows_f, rows_uv, rows_vis = [], [], []
    for wi, (s, e) in enumerate(windows):
        sel = (tracks.window == wi) | ((tracks.window == -1) & (tracks.visible[:, s:e].sum(1) >= 2))
        idx = np.nonzero(sel)[0]
        if max_tracks_per_window is not None and len(idx) > max_tracks_per_window:
            idx = np.sort(rng.choice(idx, max_tracks_per_window, replace=False))
        n = len(idx)
        if n == 0:
            continue
        fr = np.full((n, L), s, np.int64)
        fr[:, : e - s] = np.arange(s, e)
        uv = np.zeros((n, L, 2), np.float32)
        uv[:, : e - s] = tracks.xy[idx, s:e]
        vis = np.zeros((n, L), bool)
        vis[:, : e - s] = tracks.visible[idx, s:e]
        rows_f.append(fr)
        rows_uv.append(uv)
        rows_vis.append(vis)
    if not rows_f:
        raise ValueError("no track is visible in at least two frames of a window: nothing constrains the poses")
    frame = torch.from_numpy(np.concatenate(rows_f))  # [M, L]
    uv = torch.from_numpy(np.concatenate(rows_uv)).to(dtype)  # [M, L, 2]
    vis = torch.from_numpy(np.concatenate(rows_vis))  # [M, L]
    z, ok = sample_depth(depth.to(dtype), valid.bool(), frame, uv, edge_threshold)
    ok &= vis
    keep = ok.sum(1) >= 2
    n_vis, n_ok = int(vis.sum()), int(ok[keep].sum())
    log.info("observations: %d rows, %d of %d visible samples have valid depth", int(keep.sum()), n_ok, n_vis)
    if not keep.any():
        raise ValueError("no track has valid depth in two frames of a window (check the point-map mask)")
    return Observations(frame[keep], torch.where(ok[keep][..., None], uv[keep], torch.zeros_like(uv[keep])), z[keep], ok[keep], T)
