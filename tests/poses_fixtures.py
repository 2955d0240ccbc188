"""Pose test fixtures: cached synthetic clips, COLMAP/PLY readers, writers of inputs."""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gcrafter.poses.synthetic import SyntheticClip, render_clip


@pytest.fixture
def one_thread():
    """Run a test with one torch thread (small tensors: more threads only add overhead)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@functools.lru_cache(maxsize=8)
def clip(trajectory: str = "orbit", frames: int = 16, moving_object: bool = True, height: int = 96, width: int = 128) -> SyntheticClip:
    """A rendered clip, cached for the whole test run (the arrays are read-only)."""
    c = render_clip(trajectory, frames, height=height, width=width, moving_object=moving_object)
    for a in (c.frames, c.depth, c.point_map, c.mask, c.dynamic, c.c2w):
        a.setflags(write=False)
    return c


def relative_gt(c: SyntheticClip) -> np.ndarray:
    """Ground-truth camera-to-world poses re-expressed with frame 0 at the identity (our gauge)."""
    return np.linalg.inv(c.c2w[0]) @ c.c2w


def pose_errors(est_c2w, gt_c2w) -> tuple[float, float]:
    """``(max rotation error in degrees, max camera-centre error)`` in the frame-0 gauge."""
    from gcrafter.poses.metrics import rotation_angle_deg

    e = torch.as_tensor(np.asarray(est_c2w), dtype=torch.float64)
    g = torch.as_tensor(np.asarray(gt_c2w), dtype=torch.float64)
    rot = rotation_angle_deg(e[:, :3, :3].transpose(1, 2) @ g[:, :3, :3])
    return float(rot.max()), float((e[:, :3, 3] - g[:, :3, 3]).norm(dim=-1).max())


def write_mp4(path: Path, frames: np.ndarray, fps: float = 10.0) -> Path:
    """RGB ``frames [T, H, W, 3]`` uint8 to an mp4 (mp4v) with OpenCV."""
    T, H, W, _ = frames.shape
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
    assert w.isOpened()
    for f in frames:
        w.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
    w.release()
    return path


def write_png_folder(folder: Path, images: np.ndarray) -> Path:
    """``[T, H, W]`` bool/uint8 masks or ``[T, H, W, 3]`` RGB frames as ``0000.png, 0001.png, ...``."""
    folder.mkdir(parents=True, exist_ok=True)
    for t, im in enumerate(images):
        if im.dtype == bool:
            im = im.astype(np.uint8) * 255
        elif im.ndim == 3:
            im = cv2.cvtColor(im, cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(folder / f"{t:04d}.png"), im)
    return folder


def read_colmap_cameras(path: Path) -> dict[int, dict]:
    """COLMAP ``cameras.txt`` -> ``{id: {"model", "width", "height", "params"}}``."""
    cams = {}
    for line in Path(path).read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        el = line.split()
        cams[int(el[0])] = {"model": el[1], "width": int(el[2]), "height": int(el[3]), "params": [float(x) for x in el[4:]]}
    return cams


def read_colmap_images(path: Path) -> dict[int, dict]:
    """COLMAP ``images.txt`` -> ``{id: {"q", "t", "camera", "name", "points2d"}}`` (two lines per image)."""
    lines = [ln for ln in Path(path).read_text().split("\n") if not ln.startswith("#")]
    if lines and lines[-1] == "":
        lines = lines[:-1]
    assert len(lines) % 2 == 0, "images.txt must have two lines per image"
    out = {}
    for a, b in zip(lines[0::2], lines[1::2]):
        el = a.split()
        assert len(el) == 10, f"bad image line {a!r}"
        pts = b.split()
        assert len(pts) % 3 == 0
        out[int(el[0])] = {"q": np.array([float(x) for x in el[1:5]]), "t": np.array([float(x) for x in el[5:8]]),
                           "camera": int(el[8]), "name": el[9], "points2d": len(pts) // 3}
    return out


def qvec_to_rotmat(q: np.ndarray) -> np.ndarray:
    """COLMAP's ``qvec2rotmat`` (qw, qx, qy, qz)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * w * z, 2 * z * x + 2 * w * y],
        [2 * x * y + 2 * w * z, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * w * x],
        [2 * z * x - 2 * w * y, 2 * y * z + 2 * w * x, 1 - 2 * x * x - 2 * y * y],
    ])


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Minimal PLY reader (ascii / binary_little_endian, float xyz + optional uchar rgb)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply"
    fmt = header[1].split()[1]
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    props = [h.split()[1:] for h in header if h.startswith("property")]
    types = {"float": "<f4", "uchar": "u1", "double": "<f8", "int": "<i4"}
    dtype = [(name, types[t]) for t, name in props]
    if fmt == "binary_little_endian":
        rec = np.frombuffer(data[end:], dtype=dtype, count=n)
    else:
        assert fmt == "ascii"
        rows = [ln.split() for ln in data[end:].decode("ascii").splitlines() if ln.strip()]
        assert len(rows) == n
        rec = np.array([tuple(float(v) for v in r) for r in rows], dtype=[(nm, "<f8") for nm, _ in dtype]) if n else np.zeros(0, dtype)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], -1).astype(np.float32)
    names = [nm for _, nm in props]
    cols = np.stack([rec["red"], rec["green"], rec["blue"]], -1).astype(np.uint8) if "red" in names else None
    return pts, cols
