"""2D point tracks: the container, shifted windows, and the built-in Lucas-Kanade tracker.

Tracks are pixel coordinates ``xy [N, T, 2]`` (``x`` = column, ``y`` = row, pixel centres at integers)
with ``visible [N, T]``; ``window [N]`` is the id of the window a track was seeded in (``-1`` for a global
track, e.g. one from CoTracker/SpaTracker spanning the whole clip). The paper tracks in windows of 12
frames with 6 overlapping; cross-frame constraints only join frames of the same window.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from tqdm.auto import tqdm

__all__ = ["Tracks", "LKConfig", "make_windows", "track_lk", "mask_tracks"]

log = logging.getLogger(__name__)


@dataclass
class Tracks:
    """``xy [N, T, 2]`` float32 pixels, ``visible [N, T]`` bool, ``window [N]`` int (-1 = whole clip)."""

    xy: np.ndarray
    visible: np.ndarray
    window: np.ndarray

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=np.float32)
        self.visible = np.asarray(self.visible, dtype=bool)
        self.window = np.asarray(self.window, dtype=np.int64).reshape(-1)
        N = self.xy.shape[0]
        if self.xy.ndim != 3 or self.xy.shape[-1] != 2 or self.visible.shape != self.xy.shape[:2] or self.window.shape != (N,):
            raise ValueError(
                f"Tracks: expected xy [N, T, 2], visible [N, T], window [N]; got {self.xy.shape}, "
                f"{self.visible.shape}, {self.window.shape}"
            )
        self.visible &= np.isfinite(self.xy).all(-1)

    @property
    def num_tracks(self) -> int:
        return int(self.xy.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.xy.shape[1])

    @classmethod
    def global_tracks(cls, xy: np.ndarray, visible: np.ndarray | None = None) -> Tracks:
        """Whole-clip tracks ``xy [N, T, 2]`` (e.g. CoTracker/SpaTracker) with optional ``visible [N, T]``."""
        xy = np.asarray(xy, dtype=np.float32)
        vis = np.ones(xy.shape[:2], bool) if visible is None else np.asarray(visible, bool)
        return cls(xy, vis, np.full(xy.shape[0], -1))

    def subset(self, keep: np.ndarray) -> Tracks:
        return Tracks(self.xy[keep], self.visible[keep], self.window[keep])

    @staticmethod
    def concat(parts: list[Tracks], num_frames: int) -> Tracks:
        if not parts:
            return Tracks(np.zeros((0, num_frames, 2), np.float32), np.zeros((0, num_frames), bool), np.zeros(0))
        return Tracks(
            np.concatenate([p.xy for p in parts]),
            np.concatenate([p.visible for p in parts]),
            np.concatenate([p.window for p in parts]),
        )


def make_windows(num_frames: int, window: int = 12, overlap: int = 6) -> list[tuple[int, int]]:
    """Shifted windows ``[(start, end), ...]`` (end exclusive) of ``window`` frames, ``overlap`` shared.

    Stride is ``window - overlap``; the last window ends at ``num_frames`` (it may be shorter). One window
    when the clip is no longer than ``window``.
    """
    if window < 2:
        raise ValueError(f"--window must be at least 2 frames, got {window}")
    if not 0 <= overlap < window:
        raise ValueError(f"--overlap must be in [0, window), got overlap {overlap} with window {window}")
    if num_frames <= window:
        return [(0, num_frames)]
    stride = window - overlap
    out, start = [], 0
    while start < num_frames - overlap:
        end = min(start + window, num_frames)
        out.append((start, end))
        if end == num_frames:
            break
        start += stride
    if out[-1][1] - out[-1][0] < 2:  # a 1-frame tail joins nothing
        out.pop()
    return out


@dataclass
class LKConfig:
    """Knobs of the built-in tracker (pixels of the tracked frames)."""

    max_corners: int = 400  # features seeded per window (and topped up to this count when re-seeding)
    quality_level: float = 0.005  # goodFeaturesToTrack relative corner quality
    min_distance: float | None = None  # pixels between features; None = ~1.5 % of the image diagonal
    block_size: int = 5
    win_size: int = 11  # LK window (pixels); small windows mix less parallax across depth layers
    max_level: int = 3  # pyramid levels
    lk_iters: int = 50  # Lucas-Kanade iterations per level
    lk_eps: float = 0.001  # stop when an update is below this (pixels); loose values bias tracks backwards
    fb_threshold: float = 1.0  # max forward-backward error (pixels)
    reseed_ratio: float = 0.75  # re-seed when fewer than this fraction of max_corners are alive
    anchor: bool = True  # refine each step against the frame the track was seeded in (no random-walk drift)
    anchor_threshold: float = 1.0  # max disagreement (pixels) between the chained and the anchored estimate
    border: int = 3  # features closer than this to the border are dropped


def _gray(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) if frame.ndim == 3 else frame


def _inside(p: np.ndarray, h: int, w: int, border: float) -> np.ndarray:
    return (p[:, 0] >= border) & (p[:, 0] <= w - 1 - border) & (p[:, 1] >= border) & (p[:, 1] <= h - 1 - border)


def _lookup(mask: np.ndarray | None, p: np.ndarray) -> np.ndarray:
    """Nearest-pixel value of a bool mask ``[H, W]`` at points ``[n, 2]`` (False when mask is None)."""
    if mask is None:
        return np.zeros(len(p), bool)
    h, w = mask.shape
    x = np.clip(np.rint(p[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(p[:, 1]).astype(int), 0, h - 1)
    return mask[y, x]


def _seed(gray: np.ndarray, allowed: np.ndarray, existing: np.ndarray, count: int, cfg: LKConfig, min_dist: float) -> np.ndarray:
    """New corners ``[n, 2]`` in ``allowed`` (uint8 mask), at least ``min_dist`` from ``existing``."""
    if count <= 0:
        return np.zeros((0, 2), np.float32)
    m = allowed.copy()
    for x, y in existing:
        cv2.circle(m, (int(round(x)), int(round(y))), int(np.ceil(min_dist)), 0, -1)
    pts = cv2.goodFeaturesToTrack(
        gray, maxCorners=int(count), qualityLevel=cfg.quality_level, minDistance=min_dist, mask=m, blockSize=cfg.block_size
    )
    if pts is None:
        return np.zeros((0, 2), np.float32)
    return pts.reshape(-1, 2).astype(np.float32)


def _anchor_refine(grays, s, t, xy, vis, ids, nxt, ok, lk, threshold):
    """Re-track from each track's seed frame with the chained estimate as the initial flow.

    Tracks whose anchored position moves more than ``threshold`` pixels away from the chained one (an
    appearance change the template cannot follow) are dropped.
    """
    first = vis[ids].argmax(1)  # seed slot of each alive track
    out = nxt.copy()
    for k0 in np.unique(first):
        sel = np.nonzero((first == k0) & ok)[0]
        if len(sel) == 0 or s + k0 == t - 1:
            continue  # tracks seeded in the previous frame were just tracked from it
        p0 = xy[ids[sel], k0].reshape(-1, 1, 2)
        guess = nxt[sel].reshape(-1, 1, 2).copy()
        ref, st, _ = cv2.calcOpticalFlowPyrLK(grays[s + k0], grays[t], p0, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        ref = ref.reshape(-1, 2)
        good = (st.ravel() == 1) & (np.linalg.norm(ref - nxt[sel], axis=1) < threshold)
        out[sel] = ref
        ok[sel] &= good
    return out, ok


def track_lk(
    frames: np.ndarray,
    windows: list[tuple[int, int]],
    dynamic: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    cfg: LKConfig | None = None,
    progress: bool = True,
) -> Tracks:
    """Track static-background corners with pyramidal Lucas-Kanade inside each window.

    ``frames [T, H, W, 3]`` uint8 RGB (or ``[T, H, W]`` gray); ``dynamic [T, H, W]`` True where tracks may
    not live (moving objects, and e.g. the surroundings of depth edges): never seeded there, and a track
    dies when it enters; ``valid [T, H, W]`` where seeding is allowed (the predicted point-map mask). Each step is forward-backward checked; dead tracks are replaced by new
    corners when the alive count drops below ``reseed_ratio * max_corners``. Returns windowed ``Tracks``.
    """
    cfg = cfg or LKConfig()
    T, H, W = frames.shape[:3]
    grays = [_gray(f) for f in frames]
    min_dist = cfg.min_distance if cfg.min_distance is not None else max(2.0, 0.015 * float(np.hypot(H, W)))
    lk = dict(winSize=(cfg.win_size, cfg.win_size), maxLevel=cfg.max_level,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, cfg.lk_iters, cfg.lk_eps))
    border_mask = np.zeros((H, W), np.uint8)
    border_mask[cfg.border : H - cfg.border, cfg.border : W - cfg.border] = 255

    def allowed(t: int) -> np.ndarray:
        m = border_mask.copy()
        if dynamic is not None:
            m[dynamic[t]] = 0
        if valid is not None:
            m[~valid[t]] = 0
        return m

    parts: list[Tracks] = []
    for wi, (s, e) in enumerate(tqdm(windows, desc="tracking", unit="window", disable=not progress)):
        L = e - s
        xy = np.full((0, L, 2), np.nan, np.float32)
        vis = np.zeros((0, L), bool)
        pts = _seed(grays[s], allowed(s), np.zeros((0, 2)), cfg.max_corners, cfg, min_dist)
        ids = np.arange(len(pts))
        xy = np.concatenate([xy, np.full((len(pts), L, 2), np.nan, np.float32)])
        vis = np.concatenate([vis, np.zeros((len(pts), L), bool)])
        xy[ids, 0], vis[ids, 0] = pts, True
        for k in range(1, L):
            t = s + k
            if len(pts):
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(grays[t - 1], grays[t], pts.reshape(-1, 1, 2), None, **lk)
                back, st2, _ = cv2.calcOpticalFlowPyrLK(grays[t], grays[t - 1], nxt, None, **lk)
                nxt, back = nxt.reshape(-1, 2), back.reshape(-1, 2)
                fb = np.linalg.norm(back - pts, axis=1)
                ok = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.fb_threshold) & _inside(nxt, H, W, 1.0)
                if cfg.anchor:
                    nxt, ok = _anchor_refine(grays, s, t, xy, vis, ids, nxt, ok, lk, cfg.anchor_threshold)
                ok &= _inside(nxt, H, W, 1.0) & ~_lookup(None if dynamic is None else dynamic[t], nxt)
                pts, ids = nxt[ok], ids[ok]
                xy[ids, k], vis[ids, k] = pts, True
            if k < L - 1 and len(pts) < cfg.reseed_ratio * cfg.max_corners:
                new = _seed(grays[t], allowed(t), pts, cfg.max_corners - len(pts), cfg, min_dist)
                if len(new):
                    new_ids = np.arange(len(xy), len(xy) + len(new))
                    xy = np.concatenate([xy, np.full((len(new), L, 2), np.nan, np.float32)])
                    vis = np.concatenate([vis, np.zeros((len(new), L), bool)])
                    xy[new_ids, k], vis[new_ids, k] = new, True
                    pts, ids = np.concatenate([pts, new]), np.concatenate([ids, new_ids])
        keep = vis.sum(1) >= 2
        full_xy = np.full((int(keep.sum()), T, 2), np.nan, np.float32)
        full_vis = np.zeros((int(keep.sum()), T), bool)
        full_xy[:, s:e], full_vis[:, s:e] = xy[keep], vis[keep]
        parts.append(Tracks(full_xy, full_vis, np.full(int(keep.sum()), wi)))
    out = Tracks.concat(parts, T)
    log.info("tracked %d tracks in %d windows (%.1f visible frames per track)", out.num_tracks, len(windows),
             out.visible.sum(1).mean() if out.num_tracks else 0.0)
    return out


def mask_tracks(tracks: Tracks, dynamic: np.ndarray | None) -> tuple[Tracks, int]:
    """Hide observations that fall on dynamic pixels (``dynamic [T, H, W]`` True = moving).

    Returns the masked tracks and the number of observations hidden.
    """
    if dynamic is None or tracks.num_tracks == 0:
        return tracks, 0
    T, H, W = dynamic.shape
    x = np.clip(np.rint(np.nan_to_num(tracks.xy[..., 0])).astype(int), 0, W - 1)  # [N, T]
    y = np.clip(np.rint(np.nan_to_num(tracks.xy[..., 1])).astype(int), 0, H - 1)
    hit = dynamic[np.arange(T)[None, :], y, x] & tracks.visible  # [N, T]
    vis = tracks.visible & ~hit
    return Tracks(tracks.xy, vis, tracks.window), int(hit.sum())
