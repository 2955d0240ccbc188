"""End-to-end camera estimation from predicted point maps: intrinsics, tracks, optimisation.

``estimate_cameras`` is the library entry point used by ``gcrafter-poses``; inputs are numpy arrays at
the point-map resolution.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from ..geometry.cameras import intrinsics_ok
from .fusion import depth_edges
from .intrinsics import estimate_intrinsics
from .observations import build_observations
from .optimize import PoseConfig, PoseResult, optimize_poses
from .tracks import LKConfig, Tracks, make_windows, mask_tracks, track_lk

__all__ = ["ReconstructConfig", "CameraEstimate", "avoid_mask", "estimate_cameras", "resolve_intrinsics"]

log = logging.getLogger(__name__)


@dataclass
class ReconstructConfig:
    """Windowing, intrinsics, tracking and optimisation settings."""

    window: int = 12  # frames per tracking window (the paper's SpaTracker segments)
    overlap: int = 6  # frames shared by consecutive windows
    intrinsics: str = "auto"  # auto (given, else shared fit) | given | shared | per-frame
    square_pixels: bool = False  # fit fx = fy
    edge_threshold: float = 0.1  # reject depth samples across relative jumps above this
    seed_edge_threshold: float = 0.05  # LK tracks keep half a window away from depth jumps above this (0 = off)
    dynamic_dilate: int = 2  # grow dynamic masks by this many pixels (object borders blend)
    max_tracks_per_window: int | None = None  # random subset per window for the optimiser
    tracker: LKConfig = field(default_factory=LKConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)


@dataclass
class CameraEstimate:
    """Optimised cameras plus what produced them."""

    result: PoseResult
    tracks: Tracks
    windows: list[tuple[int, int]]
    K_source: str
    stats: dict


def resolve_intrinsics(point_map: np.ndarray, mask: np.ndarray, K: np.ndarray | None, mode: str, square: bool) -> tuple[np.ndarray, str]:
    """``(K [T, 4], source)`` following ``mode`` (see :class:`ReconstructConfig`)."""
    T = point_map.shape[0]
    if mode not in ("auto", "given", "shared", "per-frame"):
        raise ValueError(f"--intrinsics must be auto, given, shared or per-frame, got {mode!r}")
    if K is not None:
        K = np.broadcast_to(np.asarray(K, np.float64).reshape(-1, 4), (T, 4)).copy()
        bad = not intrinsics_ok(K)
        if bad and mode == "given":
            raise ValueError(f"--intrinsics given: the intrinsics are not usable (need finite, positive fx, fy; frame 0: {K[0].tolist()})")
        if bad:
            log.warning("ignoring the given intrinsics (non-positive or non-finite focal, frame 0: %s); fitting them "
                        "to the point map instead", K[0].tolist())
            K = None
    if mode == "given" or (mode == "auto" and K is not None):
        if K is None:
            raise ValueError("--intrinsics given: no intrinsics in the prediction file and none passed with --K")
        return K, "given"
    shared = mode in ("auto", "shared")
    try:
        Kt = estimate_intrinsics(torch.as_tensor(point_map), torch.as_tensor(mask), shared=shared, square=square)  # no copies
    except ValueError as e:
        hint = "use --intrinsics shared or give --K fx,fy,cx,cy" if not shared else "give --K fx,fy,cx,cy"
        raise ValueError(f"--intrinsics {mode}: cannot fit the intrinsics to the point map ({e}); {hint}") from e
    return Kt.numpy(), "shared fit" if shared else "per-frame fit"


def avoid_mask(depth: np.ndarray, dynamic: np.ndarray | None, edge_threshold: float, win_size: int) -> np.ndarray | None:
    """Where LK tracks may not live ``[T, H, W]``: dynamic pixels and half an LK window around depth jumps
    above ``edge_threshold`` (a window straddling an occlusion edge mixes two motions). None = nowhere."""
    avoid = dynamic
    if edge_threshold > 0:
        grow = max(2, win_size // 2)
        edges = np.stack([depth_edges(d, edge_threshold, dilate=grow) for d in depth])
        avoid = edges if avoid is None else avoid | edges
    return avoid


def _dilate(masks: np.ndarray, px: int) -> np.ndarray:
    if px <= 0:
        return masks
    k = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return np.stack([cv2.dilate(m.astype(np.uint8), k) > 0 for m in masks])


def estimate_cameras(
    point_map: np.ndarray,
    mask: np.ndarray,
    frames: np.ndarray | None = None,
    dynamic: np.ndarray | None = None,
    tracks: Tracks | None = None,
    K: np.ndarray | None = None,
    cfg: ReconstructConfig | None = None,
    progress: bool = True,
) -> CameraEstimate:
    """Camera-to-world poses of every frame of a predicted point-map video.

    ``point_map [T, H, W, 3]``, ``mask [T, H, W]`` (valid predictions), ``frames [T, H, W, 3]`` uint8
    (needed unless ``tracks`` are given), ``dynamic [T, H, W]`` (True = moving object, excluded),
    ``tracks``: external whole-clip tracks in pixels of this resolution, ``K [T, 4]`` or ``[4]``.
    """
    cfg = cfg or ReconstructConfig()
    T, H, W = point_map.shape[:3]
    if T < 2:
        raise ValueError(f"camera poses need at least 2 frames; the point map has {T}")
    if mask.shape != (T, H, W):
        raise ValueError(f"mask has shape {mask.shape}; expected {(T, H, W)} like the point map")
    if frames is not None and frames.shape[:3] != (T, H, W):
        raise ValueError(f"frames have shape {frames.shape[:3]}; expected {(T, H, W)} like the point map")
    if dynamic is not None and dynamic.shape != (T, H, W):
        raise ValueError(f"dynamic masks have shape {dynamic.shape}; expected {(T, H, W)} like the point map")
    if tracks is None and frames is None:
        raise ValueError("estimate_cameras needs the video frames (for the built-in tracker) or external tracks")
    Kt, K_source = resolve_intrinsics(point_map, mask, K, cfg.intrinsics, cfg.square_pixels)
    log.info("intrinsics (%s): fx %.2f fy %.2f cx %.2f cy %.2f (frame 0)", K_source, *Kt[0])
    windows = make_windows(T, cfg.window, cfg.overlap)
    depth = point_map[..., 2]
    dyn = None if dynamic is None else _dilate(dynamic, cfg.dynamic_dilate)
    hidden = 0
    if tracks is None:
        avoid = avoid_mask(depth, dyn, cfg.seed_edge_threshold, cfg.tracker.win_size)
        if avoid is not None:
            free = float((mask & ~avoid).sum()) / max(float(mask.sum()), 1.0)
            if free < 0.1:
                log.warning("only %.1f%% of the valid pixels are trackable after removing dynamic masks and depth "
                            "edges (a noisy point map? lower --track-edge-threshold, 0 disables it)", 100 * free)
        tracks = track_lk(frames, windows, dynamic=avoid, valid=mask, cfg=cfg.tracker, progress=progress)
        if tracks.num_tracks == 0:
            raise ValueError("the built-in tracker found no trackable static texture (check the point-map mask, "
                             "--dynamic-masks and --track-edge-threshold, or pass --tracks)")
        source = "lk"
    else:
        if tracks.num_frames != T:
            raise ValueError(f"tracks cover {tracks.num_frames} frames; the point map has {T}")
        tracks, hidden = mask_tracks(tracks, dyn)
        source = "external"
        if hidden:
            log.info("dynamic masks hid %d track observations", hidden)
    obs = build_observations(
        tracks, windows, torch.tensor(depth, dtype=torch.float64), torch.tensor(mask),
        edge_threshold=cfg.edge_threshold, max_tracks_per_window=cfg.max_tracks_per_window,
    )
    result = optimize_poses(obs, torch.from_numpy(Kt), cfg.pose, progress=progress)
    stats = dict(result.stats)
    stats.update({"tracks": tracks.num_tracks, "track_source": source, "windows": len(windows),
                  "hidden_dynamic_observations": hidden, "intrinsics_source": K_source})
    return CameraEstimate(result, tracks, windows, K_source, stats)
