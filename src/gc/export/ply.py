"""Coloured point clouds as PLY (``x y z`` float32, ``red green blue`` uchar; binary little-endian or ASCII).

Any viewer (MeshLab, CloudCompare, Open3D, Blender) opens them; :func:`read_ply` reads the binary ones back
with numpy alone. Inference writes point maps in their camera frame (OpenCV: x right, y down, z forward);
``gcrafter-poses`` writes world-frame clouds through the same writer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .points import valid_points

__all__ = ["CAMERA_FRAME_COMMENT", "PLY_DTYPE", "read_ply", "read_ply_header", "write_ply"]

_XYZ = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
PLY_DTYPE = np.dtype([*_XYZ, ("red", "u1"), ("green", "u1"), ("blue", "u1")])
CAMERA_FRAME_COMMENT = "gcrafter point map (camera frame, OpenCV axes)"


def write_ply(
    path: str | Path,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    mask: np.ndarray | None = None,
    *,
    binary: bool = True,
    comment: str | None = CAMERA_FRAME_COMMENT,
    omit_missing_colors: bool = False,
) -> int:
    """Write ``points [..., 3]`` (and ``colors [..., 3]`` uint8 or floats in [0, 1]) where ``mask`` is True.

    Non-finite points are dropped. Without ``colors`` the vertices are white, or carry no colour properties
    with ``omit_missing_colors``. ``binary=False`` writes ASCII. Written to a temporary name and renamed, so
    a reader never sees half a file. Returns the number of vertices written.
    """
    pts, col = valid_points(points, colors, mask, who=f"write_ply {path}")
    coloured = col is not None or not omit_missing_colors
    if col is None and coloured:
        col = np.full((pts.shape[0], 3), 255, dtype=np.uint8)
    vert = np.empty(pts.shape[0], dtype=PLY_DTYPE if coloured else np.dtype(_XYZ))
    vert["x"], vert["y"], vert["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    props = ["property float x", "property float y", "property float z"]
    if coloured:
        vert["red"], vert["green"], vert["blue"] = col[:, 0], col[:, 1], col[:, 2]
        props += ["property uchar red", "property uchar green", "property uchar blue"]
    lines = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0"]
    lines += [f"comment {comment}"] if comment else []
    header = "\n".join([*lines, f"element vertex {vert.shape[0]}", *props, "end_header"]) + "\n"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        if binary:
            f.write(vert.tobytes())
        elif vert.shape[0]:
            fmt = "%.7g %.7g %.7g" + (" %d %d %d" if coloured else "")
            np.savetxt(f, np.column_stack([vert[name] for name in vert.dtype.names]).astype(object), fmt=fmt)
    tmp.replace(path)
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


def read_ply(path: str | Path, mmap: bool = False) -> np.ndarray:
    """The vertices of a binary PLY written by :func:`write_ply` as a structured array (``PLY_DTYPE``, or
    ``x y z`` only for a colourless one); ``mmap=True`` maps the file instead of reading it. A file shorter than
    its header announces raises :class:`ValueError` naming it."""
    info, offset = read_ply_header(path)
    if info.get("format") != "binary_little_endian":
        raise ValueError(f"{path}: expected binary_little_endian, got {info.get('format')}")
    names = [name for _, name in info["properties"]]
    dtype = PLY_DTYPE if names == list(PLY_DTYPE.names) else np.dtype(_XYZ)
    if names != list(dtype.names):
        raise ValueError(f"{path}: vertex properties {names}; expected {list(PLY_DTYPE.names)} or x y z")
    need, have = offset + info["vertex"] * dtype.itemsize, Path(path).stat().st_size
    if have < need:
        raise ValueError(f"{path}: truncated PLY: the header announces {info['vertex']} vertices ({need} bytes), "
                         f"the file has {have} bytes")
    if mmap:
        if info["vertex"] == 0:
            return np.zeros(0, dtype)
        data = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(info["vertex"],))
    else:
        data = np.fromfile(path, dtype=dtype, count=info["vertex"], offset=offset)
    if data.shape[0] != info["vertex"]:
        raise ValueError(f"{path}: {data.shape[0]} vertices, the header says {info['vertex']}")
    return data
