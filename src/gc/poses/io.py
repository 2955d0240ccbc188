"""Readers for the pose tool: inference npz, videos or frame folders, dynamic masks, external tracks.

Every error names the file or key and what was expected, in one line.
"""

from __future__ import annotations

import logging
import zipfile
from pathlib import Path

import cv2
import numpy as np

from gcrafter.media.frames import FrameFolderSource, VideoFileSource, read_frames, read_image

from ..export.prediction import Prediction, PredictionError, read_prediction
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


def _read_arrays(path: Path, what: str) -> np.ndarray | dict[str, np.ndarray]:
    """The array of an ``.npy`` or the ``{key: array}`` of an ``.npz`` at ``path``; an unreadable file (not
    numpy, truncated, object arrays) raises ``ValueError`` naming it and ``what`` it should hold."""
    try:
        with open(path, "rb") as f:  # our handle: np.load leaks its own when the zip is broken
            z = np.load(f, allow_pickle=False)
            return z if isinstance(z, np.ndarray) else {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable .npy/.npz file of {what} ({e})") from e


def load_prediction(path: str | Path) -> Prediction:
    """Read an inference result: ``point_map`` float [T, H, W, 3] and ``mask`` bool [T, H, W] (npz).

    ``mask`` comes back as the valid pixels: the file's mask (all pixels without one) where the point is
    finite with positive depth. ``K [T, 4]`` from the file's ``intrinsics``/``K``/``focal`` keys, or None.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"prediction file not found: {path}")
    pred = read_prediction(path, kinds=("point_map",), single_frame=True, intrinsics=True)
    pm = pred.point_map  # [T, H, W, 3] float32
    if pred.mask is None:
        log.warning("%s: no 'mask' key; every pixel with finite positive depth is used", path)
        pred.mask = np.ones(pm.shape[:3], bool)
    pred.mask &= np.isfinite(pm).all(-1) & (pm[..., 2] > 0)
    if not pred.mask.any():
        raise PredictionError(f"{path}: no valid pixel (mask empty or depth not positive)")
    return pred


def load_frames(path: str | Path, allow_short: bool = False, allow_corrupt: bool = False,
                selection: tuple[int, int] = (1, -1)) -> np.ndarray:
    """RGB frames ``[T, H, W, 3]`` uint8 from a video file or a folder of images (:mod:`gcrafter.media.frames`:
    natural name order, a short video or an incomplete image refused unless allowed); ``selection``: the
    ``(process_stride, process_length)`` of the prediction (:func:`gcrafter.export.frame_selection`)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"video not found: {path}")
    return read_frames(path, *selection, allow_short=allow_short, allow_corrupt=allow_corrupt)


def load_masks(path: str | Path, allow_short: bool = False, allow_corrupt: bool = False,
               selection: tuple[int, int] = (1, -1)) -> np.ndarray:
    """Dynamic-object masks ``[T, H, W]`` bool (True = moving) from a mask video, an image folder
    (non-zero / > 127 = dynamic) or an ``.npy``/``.npz`` array (key ``masks``, ``mask`` or the only key).
    ``selection`` (as in :func:`load_frames`) picks the frames of a mask video or folder; arrays are taken as
    they are (one mask per predicted frame)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"dynamic-mask path not found: {path}")
    if path.suffix.lower() in (".npy", ".npz"):
        z = _read_arrays(path, "dynamic masks (bool [T, H, W])")
        if isinstance(z, np.ndarray):
            a = z
        else:
            keys = [k for k in ("masks", "mask", "dynamic") if k in z] or (list(z) if len(z) == 1 else [])
            if not keys:
                raise ValueError(f"{path}: expected key 'masks' (bool [T, H, W]); keys are {sorted(z)}")
            a = z[keys[0]]
        a = np.asarray(a)
        if a.ndim != 3:
            raise ValueError(f"{path}: masks have shape {a.shape}; expected [T, H, W]")
        return a > (0.5 if a.dtype.kind == "f" else 0)
    if path.is_dir():
        files = FrameFolderSource(path, *selection, allow_corrupt=allow_corrupt).files  # kept and checked
        ims = [read_image(p, cv2.IMREAD_GRAYSCALE) for p in files]
    else:
        video = VideoFileSource(path, *selection, allow_short=allow_short)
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
    z = _read_arrays(path, "tracks ([N, T, 2] pixels)")
    if isinstance(z, np.ndarray):
        raise ValueError(f"{path}: a single array; expected an .npz with key 'tracks' ([N, T, 2] pixels)")
    tk = next((k for k in ("tracks", "pred_tracks", "coords", "trajectories") if k in z), None)
    if tk is None:
        raise ValueError(f"{path}: expected key 'tracks' ([N, T, 2] pixels); keys are {sorted(z)}")
    xy = np.asarray(z[tk], np.float32)
    vk = next((k for k in ("visibility", "visible", "pred_visibility", "visibles") if k in z), None)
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
