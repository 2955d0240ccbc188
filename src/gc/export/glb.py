"""Coloured point clouds (and camera frusta) as binary glTF (``.glb``) through trimesh.

Blender (File > Import > glTF 2.0) and browser model viewers open them. Points are a glTF ``POINTS``
primitive with ``COLOR_0``; frusta are a ``LINES`` primitive. glTF defines ``COLOR_0`` as linear light, so the
sRGB colours of the video (and :data:`FRUSTUM_COLOR`) are stored decoded (:func:`srgb_to_linear_uint8`, 8 bits
as trimesh writes them): viewers re-encode them for the screen and show the video's colours, not paler ones.

The vertex data stays in the OpenCV camera axes of the point maps (x right, y down, z forward); each node carries the rotation to glTF's axes (y up,
z towards the viewer), :data:`GLTF_FROM_OPENCV`, so viewers show the scene upright and the first camera
looking into the screen.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .frusta import frustum_depth, frustum_segments
from .points import srgb_to_linear_uint8, valid_points

__all__ = ["FRUSTUM_COLOR", "GLTF_FROM_OPENCV", "write_glb"]

log = logging.getLogger(__name__)

GLTF_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])  # 180 degrees about x: y down -> up, z forward -> back
FRUSTUM_COLOR = (255, 110, 20)  # sRGB, the viewer's current-camera orange


def write_glb(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    *,
    c2w: np.ndarray | None = None,
    K: np.ndarray | None = None,
    image_size: tuple[int, int] | None = None,
    frustum_size: float | None = None,
) -> int:
    """Write ``points [..., 3]`` (``colors [..., 3]`` sRGB, uint8 or floats in [0, 1]; stored linear) where
    ``mask`` is True and finite, as node ``points``; with ``c2w [T, 4, 4]``, ``K [T, 4]`` and ``image_size = (H, W)`` also the
    camera frusta as node ``cameras`` (``frustum_size`` deep, default :func:`frustum_depth`).

    Written to a temporary name and renamed. Returns the number of points written; with nothing to write
    (no valid point, no camera) it logs a warning and writes no file.
    """
    import trimesh  # slow to import: only when a GLB is written

    pts, col = valid_points(points, colors, mask, who=f"write_glb {path}")
    scene = trimesh.Scene()
    if len(pts):
        col = None if col is None else srgb_to_linear_uint8(col)  # [N, 3]: glTF COLOR_0 is linear
        scene.add_geometry(trimesh.PointCloud(pts, colors=col), node_name="points", geom_name="points",
                           transform=GLTF_FROM_OPENCV)
    if c2w is not None:
        if K is None or image_size is None:
            raise ValueError(f"write_glb {path}: cameras need K [T, 4] and image_size (H, W) with c2w")
        depth = frustum_size or frustum_depth(pts, c2w)
        seg = frustum_segments(c2w, K, image_size[0], image_size[1], depth)  # [T, 8, 2, 3]
        lines = trimesh.load_path(seg.reshape(-1, 2, 3))
        lines.colors = np.tile([*srgb_to_linear_uint8(np.array(FRUSTUM_COLOR, np.uint8)), 255],
                               (len(lines.entities), 1)).astype(np.uint8)
        scene.add_geometry(lines, node_name="cameras", geom_name="cameras", transform=GLTF_FROM_OPENCV)
    if scene.is_empty:
        log.warning("%s: no valid point and no camera; no GLB written", path)
        return 0
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(scene.export(file_type="glb"))
    tmp.replace(path)
    return int(len(pts))
