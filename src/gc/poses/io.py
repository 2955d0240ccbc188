"""Readers for the pose tool: inference npz, videos or frame folders, dynamic masks, external tracks.

Every error names the file or key and what was expected, in one line.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gcrafter.media.frames import VideoFileSource, check_images, image_files, read_frames, read_image

from .tracks import Tracks

__all__ = [
    "Prediction",
    "load_prediction",
    "load_frames",
    "load_masks",
    "load_tracks",
    "resize_frames",
    "resize_masks",
]

log = logging.getLogger(__name__)

@dataclass
class Prediction:
    """``point_map [T, H, W, 3]`` float32, ``mask [T, H, W]`` bool, optional ``K [T, 4]`` pixels."""

    point_map: np.ndarray
    mask: np.ndarray
    K: np.ndarray | None
    path: Path


def _intrinsics_from_npz(z, T: int, H: int, W: int, path: Path) -> np.ndarray | None:
    """``K [T, 4]`` from an ``intrinsics``/``K`` key ([4], [T, 4], [3, 3] or [T, 3, 3]) or a ``focal`` key."""
    for key in ("intrinsics", "K"):
        if key in z.files:
            a = np.asarray(z[key], np.float64)
            if a.shape in ((3, 3), (T, 3, 3)):
                a = np.stack([a[..., 0, 0], a[..., 1, 1], a[..., 0, 2], a[..., 1, 2]], -1)
            if a.shape == (4,):
                a = np.broadcast_to(a, (T, 4))
            if a.shape != (T, 4):
                raise ValueError(f"{path}: key {key!r} has shape {a.shape}; expected [4], [{T}, 4], [3, 3] or [{T}, 3, 3]")
            return np.array(a)
    if "focal" in z.files:
        f = np.asarray(z["focal"], np.float64).reshape(-1)
        if f.size not in (1, T):
            raise ValueError(f"{path}: key 'focal' has {f.size} values; expected 1 or {T} (one per frame)")
        f = np.broadcast_to(f, (T,))
        return np.stack([f, f, np.full(T, (W - 1) / 2.0), np.full(T, (H - 1) / 2.0)], -1)
    return None


def load_prediction(path: str | Path) -> Prediction:
    """Read an inference result: ``point_map`` float [T, H, W, 3] and ``mask`` bool [T, H, W] (npz)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"prediction file not found: {path}")
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same one-line message
        raise ValueError(f"{path}: not a readable .npz file ({e})") from e
    if "point_map" not in z.files:
        raise ValueError(f"{path}: missing key 'point_map' (expected float [T, H, W, 3]); keys are {sorted(z.files)}")
    pm = np.asarray(z["point_map"], np.float32)
    if pm.ndim == 3 and pm.shape[-1] == 3:
        pm = pm[None]
    if pm.ndim != 4 or pm.shape[-1] != 3:
        raise ValueError(f"{path}: 'point_map' has shape {pm.shape}; expected [T, H, W, 3]")
    T, H, W, _ = pm.shape
    if "mask" in z.files:
        mask = np.asarray(z["mask"]).astype(bool)
        if mask.ndim == 2:
            mask = mask[None]
        if mask.shape != (T, H, W):
            raise ValueError(f"{path}: 'mask' has shape {mask.shape}; expected [{T}, {H}, {W}] like 'point_map'")
    else:
        log.warning("%s: no 'mask' key; every pixel with finite positive depth is used", path)
        mask = np.ones((T, H, W), bool)
    mask &= np.isfinite(pm).all(-1) & (pm[..., 2] > 0)
    if not mask.any():
        raise ValueError(f"{path}: no valid pixel (mask empty or depth not positive)")
    return Prediction(pm, mask, _intrinsics_from_npz(z, T, H, W, path), path)


def load_frames(path: str | Path, allow_short: bool = False, allow_corrupt: bool = False) -> np.ndarray:
    """RGB frames ``[T, H, W, 3]`` uint8 from a video file or a folder of images (:mod:`gcrafter.media.frames`:
    natural name order, a short video or an incomplete image refused unless allowed)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"video not found: {path}")
    return read_frames(path, allow_short=allow_short, allow_corrupt=allow_corrupt)


def load_masks(path: str | Path, allow_short: bool = False, allow_corrupt: bool = False) -> np.ndarray:
    """Dynamic-object masks ``[T, H, W]`` bool (True = moving) from a mask video, an image folder
    (non-zero / > 127 = dynamic) or an ``.npy``/``.npz`` array (key ``masks``, ``mask`` or the only key)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"dynamic-mask path not found: {path}")
    if path.suffix.lower() in (".npy", ".npz"):
        z = np.load(path, allow_pickle=False)
        if isinstance(z, np.ndarray):
            a = z
        else:
            keys = [k for k in ("masks", "mask", "dynamic") if k in z.files] or (z.files if len(z.files) == 1 else [])
            if not keys:
                raise ValueError(f"{path}: expected key 'masks' (bool [T, H, W]); keys are {sorted(z.files)}")
            a = z[keys[0]]
        a = np.asarray(a)
        if a.ndim != 3:
            raise ValueError(f"{path}: masks have shape {a.shape}; expected [T, H, W]")
        return a > (0.5 if a.dtype.kind == "f" else 0)
    if path.is_dir():
        files = image_files(path)
        check_images(files, allow_corrupt)
        ims = [read_image(p, cv2.IMREAD_GRAYSCALE) for p in files]
    else:
        video = VideoFileSource(path, allow_short=allow_short)
        video.count()  # the header check
        ims = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in video.uint8_frames()]
    shapes = {im.shape for im in ims}
    if len(shapes) != 1:
        raise ValueError(f"{path}: masks have different sizes {sorted(shapes)}")
    return np.stack(ims) > 127


def load_tracks(path: str | Path, num_frames: int, layout: str = "auto") -> Tracks:
    """External 2D tracks from an npz: ``tracks`` ``[N, T, 2]`` pixels and optional ``visibility [N, T]``.

    Also read: CoTracker's ``pred_tracks [1, T, N, 2]`` / ``pred_visibility [1, T, N]`` and
    SpaTracker-style ``[T, N, 3]`` (x, y, depth: the depth is ignored). ``layout`` = ``NT`` or ``TN``
    settles a square ambiguity; ``auto`` picks the axis whose length is ``num_frames``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"tracks file not found: {path}")
    z = np.load(path, allow_pickle=False)
    tk = next((k for k in ("tracks", "pred_tracks", "coords", "trajectories") if k in z.files), None)
    if tk is None:
        raise ValueError(f"{path}: expected key 'tracks' ([N, T, 2] pixels); keys are {sorted(z.files)}")
    xy = np.asarray(z[tk], np.float32)
    vk = next((k for k in ("visibility", "visible", "pred_visibility", "visibles") if k in z.files), None)
    vis = None if vk is None else np.asarray(z[vk])
    if xy.ndim == 4:  # batched, CoTracker [B, T, N, 2]
        if xy.shape[0] != 1:
            raise ValueError(f"{path}: '{tk}' has batch size {xy.shape[0]}; expected 1")
        xy = xy[0]
        vis = None if vis is None else vis.reshape(vis.shape[1:]) if vis.ndim == 3 else vis
        layout = "TN" if layout == "auto" else layout
    if xy.ndim != 3 or xy.shape[-1] not in (2, 3):
        raise ValueError(f"{path}: '{tk}' has shape {xy.shape}; expected [N, T, 2] (or [T, N, 2|3])")
    xy = xy[..., :2]
    if layout == "auto":
        if xy.shape[1] == num_frames:
            layout = "NT"
        elif xy.shape[0] == num_frames:
            layout = "TN"
        else:
            raise ValueError(f"{path}: '{tk}' has shape {xy.shape}; neither axis matches the {num_frames} frames")
    if layout == "TN":
        xy = xy.transpose(1, 0, 2)
        vis = None if vis is None else np.asarray(vis).T
    elif layout != "NT":
        raise ValueError(f"--tracks-layout must be auto, NT or TN, got {layout!r}")
    if xy.shape[1] != num_frames:
        raise ValueError(f"{path}: tracks cover {xy.shape[1]} frames; the video has {num_frames}")
    if vis is not None:
        vis = np.asarray(vis)
        vis = vis > 0.5 if vis.dtype.kind == "f" else vis.astype(bool)
        if vis.shape != xy.shape[:2]:
            raise ValueError(f"{path}: '{vk}' has shape {vis.shape}; expected {xy.shape[:2]} like the tracks")
    return Tracks.global_tracks(xy, vis)


def resize_frames(frames: np.ndarray, height: int, width: int) -> np.ndarray:
    """Area-resample ``frames [T, h, w, 3]`` to ``height x width``."""
    if frames.shape[1:3] == (height, width):
        return frames
    return np.stack([cv2.resize(f, (width, height), interpolation=cv2.INTER_AREA) for f in frames])


def resize_masks(masks: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-resample bool ``masks [T, h, w]`` to ``height x width``."""
    if masks.shape[1:3] == (height, width):
        return masks
    return np.stack([cv2.resize(m.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST) > 0 for m in masks])
