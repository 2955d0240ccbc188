"""Coloured point clouds as binary little-endian PLY (``x y z`` float32, ``red green blue`` uchar).

Any viewer (MeshLab, CloudCompare, Open3D, Blender) opens them; :func:`read_ply` reads them back with numpy
alone. Coordinates are the camera frame of the point map (OpenCV: x right, y down, z forward).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["PLY_DTYPE", "read_ply", "read_ply_header", "write_ply"]

PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None, mask: np.ndarray | None = None) -> int:
    """Write ``points [..., 3]`` (and ``colors [..., 3]`` uint8 or floats in [0, 1]) where ``mask`` is True.

    Non-finite points are dropped. Returns the number of vertices written.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    keep = np.isfinite(pts).all(axis=1)
    if mask is not None:
        keep &= np.asarray(mask, dtype=bool).reshape(-1)
    if colors is None:
        col = np.full((pts.shape[0], 3), 255, dtype=np.uint8)
    else:
        col = np.asarray(colors).reshape(-1, 3)
        if col.dtype != np.uint8:
            col = (np.clip(col.astype(np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    vert = np.empty(int(keep.sum()), dtype=PLY_DTYPE)
    vert["x"], vert["y"], vert["z"] = pts[keep, 0], pts[keep, 1], pts[keep, 2]
    vert["red"], vert["green"], vert["blue"] = col[keep, 0], col[keep, 1], col[keep, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment gcrafter point map (camera frame, OpenCV axes)\n"
        f"element vertex {vert.shape[0]}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(vert.tobytes())
    return int(vert.shape[0])


def read_ply_header(path: str | Path) -> tuple[dict, int]:
    """``({"format": ..., "vertex": count, "properties": [(type, name), ...]}, header_bytes)``."""
    info: dict = {"properties": []}
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise ValueError(f"{path}: not a PLY file (first line is not 'ply')")
        while True:
            line = f.readline()
            if not line:
                raise ValueError(f"{path}: PLY header has no end_header")
            words = line.decode("ascii").split()
            if not words:
                continue
            if words[0] == "format":
                info["format"] = words[1]
            elif words[0] == "element" and words[1] == "vertex":
                info["vertex"] = int(words[2])
            elif words[0] == "property":
                info["properties"].append((words[1], words[2]))
            elif words[0] == "end_header":
                return info, f.tell()


def read_ply(path: str | Path) -> np.ndarray:
    """The vertices of a PLY written by :func:`write_ply` as a structured array (``PLY_DTYPE``)."""
    info, offset = read_ply_header(path)
    if info.get("format") != "binary_little_endian":
        raise ValueError(f"{path}: expected binary_little_endian, got {info.get('format')}")
    data = np.fromfile(path, dtype=PLY_DTYPE, count=info["vertex"], offset=offset)
    if data.shape[0] != info["vertex"]:
        raise ValueError(f"{path}: {data.shape[0]} vertices, the header says {info['vertex']}")
    return data
