"""Inputs of the viewer, checked up front and read with bounded memory.

:func:`check_inputs` reads only headers (and counts the video's frames), so a bad argument stops before any
server starts. :func:`load_frame_clouds` then streams the point map one frame at a time out of the ``.npz``
and keeps only its subsampling grid; :func:`load_pose_scene` keeps at most a given number of fused and
dynamic points of a ``gcrafter-poses`` folder (``poses.npz``, ``points_static.ply``, ``points_dynamic.npz``).
"""

from __future__ import annotations

import logging
import math
import zipfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..export.npz import iter_npz_rows, read_npz_header
from ..export.ply import read_ply, read_ply_header
from ..export.points import colors_to_uint8
from ..export.prediction import PredictionError, frame_selection, frame_selection_text
from ..export.prediction import _intrinsics as npz_intrinsics
from ..geometry.cameras import intrinsics_ok
from ..media.frames import FrameSource, open_source
from .scene import FrameClouds, PoseScene, depth_colors, even_subset, relative_jump, thumbnail, thumbnail_size

__all__ = ["ViewInputs", "check_inputs", "load_frame_clouds", "load_pose_scene"]

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]


@dataclass
class ViewInputs:
    """Checked inputs: the result ``.npz`` with ``T`` frames of ``H x W`` points (``has_mask``), the video
    (or None), the ``gcrafter-poses`` folder (or None) and the intrinsics ``K [T, 4]`` found (or None)."""

    result: Path
    num_frames: int
    height: int
    width: int
    has_mask: bool
    video: FrameSource | None
    poses: Path | None
    K: np.ndarray | None


def _check_result(path: Path) -> tuple[int, int, int, bool]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected the .npz of gcrafter-infer)")
    try:
        hdr = read_npz_header(path)
    except (OSError, zipfile.BadZipFile, ValueError) as e:
        raise ValueError(f"{path}: not a readable .npz file ({e})") from e
    if "point_map" not in hdr:
        raise ValueError(f"{path}: missing key 'point_map' (expected float [T, H, W, 3]); keys are {sorted(hdr)}")
    shape, dtype = hdr["point_map"]
    if len(shape) != 4 or shape[-1] != 3 or min(shape) == 0 or dtype.kind != "f":
        raise ValueError(f"{path}: 'point_map' is {dtype} {list(shape)}; expected float [T, H, W, 3]")
    T, H, W, _ = shape
    if "mask" in hdr:
        if tuple(hdr["mask"][0]) != (T, H, W):
            raise ValueError(f"{path}: 'mask' has shape {list(hdr['mask'][0])}; expected [{T}, {H}, {W}] like 'point_map'")
        return T, H, W, True
    log.warning("%s: no 'mask' key; every point with a finite positive depth is shown", path)
    return T, H, W, False


def _result_intrinsics(path: Path, T: int, H: int, W: int) -> np.ndarray | None:
    """``K [T, 4]`` from the result's ``intrinsics``/``K``/``focal`` (as :func:`gcrafter.export.read_prediction`
    reads them), or None: then the camera view draws no frustum."""
    with np.load(path, allow_pickle=False) as z:
        key = next((k for k in ("intrinsics", "K", "focal") if k in z.files), None)
        if key is None:
            return None
        try:
            K = npz_intrinsics(z, key, T, H, W, path)
        except PredictionError as e:
            log.warning("%s; the camera view draws no frustum", e)
            return None
        except (OSError, ValueError, zipfile.BadZipFile, zlib.error, EOFError) as e:
            log.warning("%s: key %r is unreadable (%s); the camera view draws no frustum", path, key, e)
            return None
    if not intrinsics_ok(K):
        log.warning("%s: key %r holds no usable intrinsics (need finite, positive fx, fy; frame 0: %s); the camera "
                    "view draws no frustum", path, key, K[0].tolist())
        return None
    return K


def _check_video(path: Path, T: int, H: int, W: int, flag: str = "--video",
                 selection: tuple[int, int] = (1, -1)) -> FrameSource:
    """The frames of ``path`` the result holds: ``selection = (process_stride, process_length)`` of
    :func:`~gcrafter.export.frame_selection`."""
    source = open_source(path, *selection)  # InputError (a ValueError) names the file
    n = source.count()
    if n != T:
        raise ValueError(f"{flag} {path}: {n} frames{frame_selection_text(selection)}, but the result has {T}")
    h, w = source.height, source.width
    if (h, w) != (H, W) and abs(w / h - W / H) > 0.01 * W / H:
        raise ValueError(f"{flag} {path}: frames are {w}x{h}, the point map {W}x{H} (aspect ratios differ)")
    return source


def _check_poses(folder: Path, T: int, H: int, W: int) -> np.ndarray:
    if not folder.is_dir():
        raise FileNotFoundError(f"--poses {folder}: no such folder (expected the --out folder of gcrafter-poses)")
    f = folder / "poses.npz"
    if not f.is_file():
        raise FileNotFoundError(f"--poses {folder}: no poses.npz (expected the --out folder of gcrafter-poses)")
    try:
        with np.load(f, allow_pickle=False) as z:
            c2w = np.asarray(z["c2w"], np.float64)
            K = np.asarray(z["K"], np.float64)
            size = tuple(int(v) for v in z["image_size"]) if "image_size" in z.files else (H, W)
            scale = np.asarray(z["depth_scale"]) if "depth_scale" in z.files else None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise ValueError(f"--poses {f}: not a poses.npz with 'c2w' [T, 4, 4] and 'K' [T, 4] ({e})") from e
    if c2w.shape != (T, 4, 4) or K.shape != (T, 4) or not np.isfinite(c2w).all():
        raise ValueError(f"--poses {f}: c2w {list(c2w.shape)} and K {list(K.shape)}; expected finite "
                         f"[{T}, 4, 4] and [{T}, 4] for the {T} frames of the result")
    if size != (H, W):
        raise ValueError(f"--poses {f}: cameras are for {size[1]}x{size[0]} images, the point map is {W}x{H}")
    if scale is not None and scale.shape != (T,):
        raise ValueError(f"--poses {f}: 'depth_scale' has shape {list(scale.shape)}; expected [{T}]")
    static = folder / "points_static.ply"
    if static.is_file():
        info, _ = read_ply_header(static)  # ValueError names the file
        if info.get("format") == "binary_little_endian":
            read_ply(static, mmap=True)  # and a truncated body
    if (folder / "points_dynamic.npz").is_file():
        _dynamic_header(folder / "points_dynamic.npz")
    return K


def check_inputs(result: str | Path, video: str | Path | None = None, poses: str | Path | None = None) -> ViewInputs:
    """Everything the viewer reads, checked from headers: :class:`FileNotFoundError` or :class:`ValueError`
    with a one-line message naming the file or flag. Without ``video``, a ``poses`` folder's ``images/``
    (the frames at the point-map resolution) colour the points."""
    result = Path(result)
    T, H, W, has_mask = _check_result(result)
    K = _result_intrinsics(result, T, H, W)
    poses = Path(poses) if poses is not None else None
    if poses is not None:
        K = _check_poses(poses, T, H, W)
    source = None
    if video is not None:
        source = _check_video(Path(video), T, H, W, selection=frame_selection(result))
    elif poses is not None and (poses / "images").is_dir():
        source = _check_video(poses / "images", T, H, W, flag="--poses")
        log.info("colours from %s", poses / "images")
    return ViewInputs(result, T, H, W, has_mask, source, poses, K)


def _video_frames(source: FrameSource, H: int, W: int) -> Iterator[np.ndarray]:
    """RGB uint8 ``[H, W, 3]`` frames at the point-map size, one at a time."""
    for chunk in source.chunks(1):
        rgb = colors_to_uint8(chunk.permute(0, 2, 3, 1).numpy())  # [n, h, w, 3]
        for frame in rgb:
            if frame.shape[:2] != (H, W):
                frame = cv2.resize(frame, (W, H), interpolation=cv2.INTER_AREA)
            yield frame


def load_frame_clouds(inputs: ViewInputs, stride: int, progress: Progress | None = None,
                      thumbnail_side: int = 256) -> FrameClouds:
    """Every ``stride``-th pixel (rows and columns) of every frame, streamed: at most one full frame of the
    point map, mask and video is in memory besides the kept grid. The edge filter's depth jumps are taken
    on the full frame (:func:`~gcrafter.poses.fusion.relative_jump`). Points in the mask that are not finite
    or not in front (z <= 0) are dropped with one counted warning. ``progress(done, total)`` after each frame."""
    T, H, W, s = inputs.num_frames, inputs.height, inputs.width, stride
    h, w = math.ceil(H / s), math.ceil(W / s)
    points = np.empty((T, h, w, 3), np.float32)
    mask = np.empty((T, h, w), bool)
    colors = np.empty((T, h, w, 3), np.uint8)
    jump = np.empty((T, h, w), np.float16)
    images = np.empty((T, *thumbnail_size(H, W, thumbnail_side), 3), np.uint8)
    pm_rows = iter_npz_rows(inputs.result, "point_map")
    mk_rows = iter_npz_rows(inputs.result, "mask") if inputs.has_mask else None
    frames = _video_frames(inputs.video, H, W) if inputs.video is not None else None
    dropped = 0
    for t in range(T):
        pm = next(pm_rows)[0]  # [H, W, 3], the file's float type
        points[t] = pm[::s, ::s]
        ok = np.isfinite(points[t]).all(-1) & (points[t, ..., 2] > 0)  # [h, w]
        z = pm[..., 2].astype(np.float32)  # [H, W]: the neighbours of the edge filter
        if mk_rows is not None:
            mk = next(mk_rows)[0].astype(bool)  # [H, W]
            dropped += int((mk[::s, ::s] & ~ok).sum())
            ok &= mk[::s, ::s]
            z[~mk] = np.nan
        mask[t] = ok
        jump[t] = relative_jump(z, s)
        if frames is not None:
            rgb = next(frames)
            colors[t] = rgb[::s, ::s]
            images[t] = thumbnail(rgb, thumbnail_side)
        if progress is not None:
            progress(t + 1, T)
    if dropped:
        log.warning("%s: %d kept points in the mask are not finite or not in front of the camera (z <= 0); "
                    "not drawn", inputs.result, dropped)
    if frames is None:
        depth_colors(points[..., 2], mask, out=colors)
        th, tw = images.shape[1:3]
        for t in range(T):
            images[t] = cv2.resize(colors[t], (tw, th), interpolation=cv2.INTER_NEAREST)
    return FrameClouds(points, mask, colors, images, s, (H, W), jump)


def _static_cloud(path: Path, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    info, _ = read_ply_header(path)
    if info.get("format") == "binary_little_endian":
        v = read_ply(path, mmap=True)
        idx = even_subset(len(v), max_points)
        sel = v[idx]
        pts = np.stack([sel["x"], sel["y"], sel["z"]], -1).astype(np.float32)
        has_rgb = "red" in (v.dtype.names or ())
        cols = np.stack([sel["red"], sel["green"], sel["blue"]], -1) if has_rgb else None
    else:  # --ascii-ply: trimesh parses the text
        import trimesh

        cloud = trimesh.load(path, file_type="ply")
        idx = even_subset(len(cloud.vertices), max_points)
        pts = np.asarray(cloud.vertices, np.float32)[idx]
        rgba = getattr(cloud, "colors", None)
        cols = np.asarray(rgba)[idx, :3].astype(np.uint8) if rgba is not None and len(rgba) else None
    if cols is None:
        cols = np.full((len(pts), 3), 180, np.uint8)
    return pts, np.ascontiguousarray(cols, np.uint8)


def _dynamic_header(path: Path) -> int:
    """The number ``N`` of dynamic points in ``points_dynamic.npz`` (``points [N, 3]``, ``colors [N, 3]``,
    ``frame [N]``), checked from its header."""
    try:
        hdr = read_npz_header(path)
    except (OSError, zipfile.BadZipFile, ValueError) as e:
        raise ValueError(f"--poses {path}: not a readable .npz file ({e})") from e
    for key, tail in (("points", (3,)), ("colors", (3,)), ("frame", ())):
        if key not in hdr or tuple(hdr[key][0][1:]) != tail or hdr[key][0][0] != hdr["points"][0][0]:
            raise ValueError(f"{path}: expected points [N, 3], colors [N, 3] and frame [N]; got "
                             f"{ {k: list(v[0]) for k, v in hdr.items()} }")
    return int(hdr["points"][0][0])


def _dynamic_points(path: Path, T: int, max_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = _dynamic_header(path)
    step = max(1, math.ceil(n / max_points))
    chunk = 1 << 20
    keep_p, keep_c, keep_f = [], [], []
    for p, c, f in zip(*(iter_npz_rows(path, k, chunk) for k in ("points", "colors", "frame"))):
        keep_p.append(np.asarray(p[::step], np.float32))
        keep_c.append(np.asarray(c[::step]).astype(np.uint8))
        keep_f.append(np.asarray(f[::step], np.int64))
    pts = np.concatenate(keep_p) if keep_p else np.zeros((0, 3), np.float32)
    cols = np.concatenate(keep_c) if keep_c else np.zeros((0, 3), np.uint8)
    frame = np.concatenate(keep_f) if keep_f else np.zeros(0, np.int64)
    if len(frame) and (frame.min() < 0 or frame.max() >= T):
        raise ValueError(f"{path}: 'frame' values span [{frame.min()}, {frame.max()}]; expected [0, {T - 1}]")
    order = np.argsort(frame, kind="stable")
    start = np.searchsorted(frame[order], np.arange(T + 1))
    return pts[order], cols[order], start


def load_pose_scene(folder: Path, T: int, H: int, W: int, max_static: int, max_dynamic: int) -> PoseScene:
    """The cameras and at most ``max_static`` fused / ``max_dynamic`` dynamic points (evenly spread)
    of a ``gcrafter-poses`` folder already checked by :func:`check_inputs`."""
    with np.load(folder / "poses.npz", allow_pickle=False) as z:
        c2w = np.asarray(z["c2w"], np.float64)
        K = np.asarray(z["K"], np.float64)
        scale = np.asarray(z["depth_scale"], np.float64) if "depth_scale" in z.files else np.ones(T)
    if scale.shape != (T,):
        raise ValueError(f"{folder / 'poses.npz'}: 'depth_scale' has shape {list(scale.shape)}; expected [{T}]")
    static = folder / "points_static.ply"
    if static.is_file():
        sp, sc = _static_cloud(static, max_static)
    else:
        log.warning("%s: no points_static.ply; the world view shows cameras only", folder)
        sp, sc = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    dyn = folder / "points_dynamic.npz"
    if dyn.is_file():
        dp, dc, start = _dynamic_points(dyn, T, max_dynamic)
    else:
        dp, dc, start = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros(T + 1, np.int64)
    return PoseScene(c2w, K, (H, W), scale, sp, sc, dp, dc, start)
