"""Procedural RGB-D videos with exact geometry: the built-in ``synthetic`` data source.

Each sequence is a random open-top room (a textured ground disc, finite-height walls, boxes and spheres)
seen by a smoothly moving pinhole camera whose focal length varies smoothly. Depth is ray cast in
numpy (float64): a ray ``d = R @ [(u - cx) / fx, (v - cy) / fy, 1]`` from the camera centre hits at
``o + t d``, so ``t`` is the planar depth ``z`` exactly. Pixels whose ray leaves the scene (sky above the
walls, ground beyond the disc) are invalid. Everything is a pure function of ``(seed, split, index, frame)``.

World frame: y up, ground plane ``y = 0``. Camera frame: OpenCV (x right, y down, z forward); poses are
camera-to-world ``4x4`` (``X_world = R X_cam + o``).
"""

from __future__ import annotations

import logging
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_prep.build import BuildOptions, build
from data_prep.readers.base import RawFrame, Reader, SequenceRef

__all__ = ["FPS", "IDS", "Scene", "SyntheticReader", "camera_at", "ensure_synthetic_shards", "make_scene", "render_frame",
           "render_sequence"]

FPS = 10.0  # frames per second of the camera path
log = logging.getLogger(__name__)
IDS = {"sky": 0, "ground": 1, "wall": 2, "box": 3, "sphere": 4}
_EPS = 1e-6


@dataclass
class Scene:
    """Geometry, materials and camera-path parameters of one sequence."""

    ground_radius: float
    walls: list[tuple[int, float, float, float, np.ndarray]]  # (axis 0=x/2=z, position, extent, height, colour)
    box_min: np.ndarray  # [Nb, 3]
    box_max: np.ndarray  # [Nb, 3]
    box_color: np.ndarray  # [Nb, 3]
    sphere_c: np.ndarray  # [Ns, 3]
    sphere_r: np.ndarray  # [Ns]
    sphere_color: np.ndarray  # [Ns, 3]
    light: np.ndarray  # [3] unit vector towards the light
    path: dict  # camera path parameters


def _split_code(split: str) -> int:
    return zlib.crc32(split.encode("utf-8"))


def make_scene(seed: int, index: int, split: str = "train") -> Scene:
    """The random scene of sequence ``index`` (deterministic in ``seed``, ``split``, ``index``)."""
    rng = np.random.default_rng([int(seed), _split_code(split), int(index)])
    half_x = rng.uniform(4.0, 7.0)  # side walls at x = +-half_x
    half_z = 20.0  # end walls at z = +-half_z
    walls = []
    for axis, pos, extent in ((0, half_x, half_z), (0, -half_x, half_z), (2, half_z, half_x), (2, -half_z, half_x)):
        if axis == 0 and rng.random() < 0.3:
            continue  # an open side: far ground and sky
        walls.append((axis, pos, extent, rng.uniform(2.0, 4.0), rng.uniform(0.35, 0.9, 3)))
    z_amp = rng.uniform(2.0, 4.0)
    path = {
        "x_amp": rng.uniform(0.3, 1.0), "x_w": rng.uniform(0.3, 0.8), "x_ph": rng.uniform(0, 2 * math.pi),
        "y0": rng.uniform(1.2, 1.8), "y_amp": rng.uniform(0.05, 0.2), "y_w": rng.uniform(0.5, 1.2),
        "y_ph": rng.uniform(0, 2 * math.pi),
        "z_amp": z_amp, "z_w": rng.uniform(0.15, 0.35), "z_ph": rng.uniform(0, 2 * math.pi),
        "yaw0": rng.choice([0.0, math.pi]) + rng.uniform(-0.3, 0.3), "yaw_amp": rng.uniform(0.1, 0.5),
        "yaw_w": rng.uniform(0.2, 0.6), "yaw_ph": rng.uniform(0, 2 * math.pi),
        "pitch0": rng.uniform(-0.25, 0.08), "pitch_amp": rng.uniform(0.0, 0.08), "pitch_w": rng.uniform(0.3, 0.9),
        "pitch_ph": rng.uniform(0, 2 * math.pi),
        "fov0": rng.uniform(math.radians(50), math.radians(75)), "f_amp": rng.uniform(0.05, 0.2),
        "f_w": rng.uniform(0.3, 1.0), "f_ph": rng.uniform(0, 2 * math.pi),
    }

    def place(size: float) -> tuple[float, float]:
        """A ground position whose footprint (radius ``size``) keeps >= 0.5 m from the camera's reach."""
        while True:
            x = rng.uniform(-half_x + size, half_x - size)
            z = rng.uniform(-half_z + size + 0.5, half_z - size - 0.5)
            if abs(x) - size > 1.5 or abs(z) - size > z_amp + 1.5:
                return x, z

    nb, ns = int(rng.integers(4, 9)), int(rng.integers(3, 7))
    bmin, bmax = np.zeros((nb, 3)), np.zeros((nb, 3))
    for i in range(nb):
        sx, sy, sz = rng.uniform(0.4, 2.0), rng.uniform(0.4, 2.2), rng.uniform(0.4, 2.0)
        x, z = place(0.75 * max(sx, sz))
        y0 = 0.0 if rng.random() < 0.8 else rng.uniform(0.3, 1.5)
        bmin[i] = (x - sx / 2, y0, z - sz / 2)
        bmax[i] = (x + sx / 2, y0 + sy, z + sz / 2)
    sc, sr = np.zeros((ns, 3)), np.zeros(ns)
    for i in range(ns):
        r = rng.uniform(0.3, 1.0)
        x, z = place(r)
        sc[i] = (x, r if rng.random() < 0.6 else rng.uniform(r, 2.5), z)
        sr[i] = r
    light = np.array([rng.uniform(-0.5, 0.5), 1.0, rng.uniform(-0.5, 0.5)])
    return Scene(
        ground_radius=40.0, walls=walls, box_min=bmin, box_max=bmax, box_color=rng.uniform(0.2, 0.95, (nb, 3)),
        sphere_c=sc, sphere_r=sr, sphere_color=rng.uniform(0.2, 0.95, (ns, 3)), light=light / np.linalg.norm(light),
        path=path,
    )


def camera_at(scene: Scene, frame: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """``(c2w [4, 4], K [4])`` of frame ``frame`` (time ``frame / FPS`` s); OpenCV camera, centred principal point."""
    p, t = scene.path, frame / FPS
    o = np.array([
        p["x_amp"] * math.sin(p["x_w"] * t + p["x_ph"]),
        p["y0"] + p["y_amp"] * math.sin(p["y_w"] * t + p["y_ph"]),
        p["z_amp"] * math.sin(p["z_w"] * t + p["z_ph"]),
    ])
    yaw = p["yaw0"] + p["yaw_amp"] * math.sin(p["yaw_w"] * t + p["yaw_ph"])
    pitch = p["pitch0"] + p["pitch_amp"] * math.sin(p["pitch_w"] * t + p["pitch_ph"])
    fwd = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch)])
    right = np.cross(np.array([0.0, -1.0, 0.0]), fwd)  # camera x = y_cam x z_cam, y_cam ~ world down
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)  # camera y = z x x
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, fwd, o
    fov = p["fov0"] * (1.0 + p["f_amp"] * math.sin(p["f_w"] * t + p["f_ph"]))
    f = (width / 2.0) / math.tan(fov / 2.0)
    return c2w, np.array([f, f, (width - 1) / 2.0, (height - 1) / 2.0])


def _hash01(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Deterministic per-cell pseudo-random value in [0, 1) from integer cell coordinates."""
    h = (a.astype(np.int64) * 73856093) ^ (b.astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float64) / 65536.0


def _albedo(kind: int, P: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Procedural texture ``[N, 3]`` at world points ``P [N, 3]`` of surfaces of ``kind``."""
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    if kind == IDS["ground"]:
        cx, cz = np.floor(x), np.floor(z)
        checker = ((cx + cz) % 2)[:, None]
        tint = _hash01(cx, cz)[:, None]
        fine = 0.08 * np.sin(7.0 * x)[:, None] * np.sin(5.0 * z)[:, None]
        col = np.where(checker > 0, [0.55, 0.5, 0.42], [0.3, 0.36, 0.28]) * (0.8 + 0.4 * tint)
        return col + fine
    if kind == IDS["wall"]:
        row = np.floor(y / 0.25)
        u = (x + z) / 0.5 + 0.5 * (row % 2)
        mortar = (((y / 0.25) % 1.0) < 0.08) | ((u % 1.0) < 0.05)
        brick = base[None, :] * (0.75 + 0.5 * _hash01(np.floor(u), row)[:, None])
        return np.where(mortar[:, None], 0.85, brick)
    if kind == IDS["box"]:
        g = ((np.floor(x / 0.25) + np.floor(y / 0.25) + np.floor(z / 0.25)) % 2)[:, None]
        return base * (0.7 + 0.3 * g)
    stripes = ((np.floor(4 * np.arctan2(z, x) / math.pi) + np.floor(y / 0.2)) % 2)[:, None]
    return base * (0.65 + 0.35 * stripes)


def _screen_box(c_world: np.ndarray, r: float, c2w: np.ndarray, K: np.ndarray, height: int, width: int):
    """Conservative ``(row slice, col slice)`` covering a bounding sphere's projection; None if behind."""
    fx, fy, cx, cy = K
    x, y, z = c2w[:3, :3].T @ (c_world - c2w[:3, 3])
    if z + r <= 0:
        return None
    if z - r <= 1e-3:
        return slice(0, height), slice(0, width)
    us = [fx * (x + sx * r) / (z + sz * r) + cx for sx in (-1, 1) for sz in (-1, 1)]
    vs = [fy * (y + sy * r) / (z + sz * r) + cy for sy in (-1, 1) for sz in (-1, 1)]
    c0, c1 = max(0, math.floor(min(us)) - 1), min(width, math.ceil(max(us)) + 2)
    r0, r1 = max(0, math.floor(min(vs)) - 1), min(height, math.ceil(max(vs)) + 2)
    if c0 >= c1 or r0 >= r1:
        return None
    return slice(r0, r1), slice(c0, c1)


def render_frame(scene: Scene, c2w: np.ndarray, K: np.ndarray, height: int, width: int) -> dict[str, np.ndarray]:
    """Ray cast one frame: ``rgb`` uint8 ``[H, W, 3]``, ``depth`` float32 (0 = invalid), ``mask`` bool,
    ``ids`` int8 surface kind (:data:`IDS`), ``points`` float64 ``[H, W, 3]`` world hit points (NaN = sky).

    Rays are per-axis ``[H, W]`` arrays; boxes and spheres are only tested inside the screen rectangle of
    their bounding sphere (an exact speed-up: rays outside it cannot hit them). The cast pass keeps the
    nearest ``t`` and primitive index; normals and textures are computed afterwards per primitive.
    """
    fx, fy, cx, cy = K
    R, o = c2w[:3, :3], c2w[:3, 3]
    a = ((np.arange(width, dtype=np.float64) - cx) / fx)[None, :]  # [1, W] camera x/z
    b = ((np.arange(height, dtype=np.float64) - cy) / fy)[:, None]  # [H, 1] camera y/z
    d = [R[k, 0] * a + R[k, 1] * b + R[k, 2] for k in range(3)]  # 3 x [H, W] world directions (camera z = 1)
    best = np.full((height, width), np.inf)
    prim = np.full((height, width), -1, np.int16)
    full = (slice(0, height), slice(0, width))
    prims: list[tuple[int, object]] = []  # (kind, parameters) per primitive index

    def take(sl, t: np.ndarray, ok: np.ndarray, kind: int, params) -> None:
        bv = best[sl]
        hit = ok & (t > _EPS) & (t < bv)
        prims.append((kind, params))
        if hit.any():
            bv[hit] = t[hit]
            prim[sl][hit] = len(prims) - 1

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = -o[1] / d[1]
        hx, hz = o[0] + t * d[0], o[2] + t * d[2]
        take(full, t, (d[1] < 0) & (hx * hx + hz * hz <= scene.ground_radius**2), IDS["ground"], None)
        for wall in scene.walls:
            axis, pos, extent, h, _ = wall
            other = 2 - axis
            t = (pos - o[axis]) / d[axis]
            hy, ho = o[1] + t * d[1], o[other] + t * d[other]
            take(full, t, (hy >= 0) & (hy <= h) & (np.abs(ho) <= extent), IDS["wall"], wall)
        for i in range(len(scene.box_min)):
            bmin, bmax = scene.box_min[i], scene.box_max[i]
            sl = _screen_box((bmin + bmax) / 2, float(np.linalg.norm(bmax - bmin)) / 2, c2w, K, height, width)
            if sl is None:
                continue
            tmin = tmax = None
            for k in range(3):
                inv = 1.0 / d[k][sl]
                t1, t2 = (bmin[k] - o[k]) * inv, (bmax[k] - o[k]) * inv
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                tmin = lo if tmin is None else np.maximum(tmin, lo)
                tmax = hi if tmax is None else np.minimum(tmax, hi)
            take(sl, tmin, tmax >= tmin, IDS["box"], i)
        for i in range(len(scene.sphere_r)):
            c, r = scene.sphere_c[i], scene.sphere_r[i]
            sl = _screen_box(c, float(r), c2w, K, height, width)
            if sl is None:
                continue
            dk = [x[sl] for x in d]
            oc = o - c
            aa = dk[0] * dk[0] + dk[1] * dk[1] + dk[2] * dk[2]
            bb = dk[0] * oc[0] + dk[1] * oc[1] + dk[2] * oc[2]
            disc = bb * bb - aa * (oc @ oc - r * r)
            take(sl, (-bb - np.sqrt(np.maximum(disc, 0.0))) / aa, disc >= 0, IDS["sphere"], i)

    valid = prim >= 0
    tv = np.where(valid, best, np.nan)
    P = np.stack([o[k] + tv * d[k] for k in range(3)], -1)  # [H, W, 3], NaN = sky
    kinds = np.array([k for k, _ in prims] or [0], np.int8)
    ids = np.where(valid, kinds[np.maximum(prim, 0)], IDS["sky"]).astype(np.int8)
    rgb = np.zeros((height, width, 3), np.float32)
    flat_prim, flat_P, flat_rgb = prim.reshape(-1), P.reshape(-1, 3), rgb.reshape(-1, 3)
    order = np.argsort(flat_prim, kind="stable")
    bounds = np.searchsorted(flat_prim[order], np.arange(-1, len(prims) + 1))
    for p_idx, (kind, params) in enumerate(prims):
        idx = order[bounds[p_idx + 1] : bounds[p_idx + 2]]
        if idx.size == 0:
            continue
        Pp = flat_P[idx]
        if kind == IDS["ground"]:
            nrm, col, origin = np.array([0.0, 1.0, 0.0]), None, 0.0
        elif kind == IDS["wall"]:
            axis, pos, _, _, col = params
            nrm = np.zeros(3)
            nrm[axis] = -math.copysign(1.0, pos)
            origin = 0.0
        elif kind == IDS["box"]:
            bmin, bmax = scene.box_min[params], scene.box_max[params]
            dist = np.minimum(np.abs(Pp - bmin), np.abs(Pp - bmax))  # [n, 3] distance to each slab face
            ax = dist.argmin(1)
            nrm = np.zeros_like(Pp)
            centre = (bmin + bmax) / 2
            nrm[np.arange(len(idx)), ax] = np.sign(Pp[np.arange(len(idx)), ax] - centre[ax])
            col, origin = scene.box_color[params], 0.0
        else:
            c = scene.sphere_c[params]
            nrm, col, origin = (Pp - c) / scene.sphere_r[params], scene.sphere_color[params], c
        shade = 0.35 + 0.65 * np.clip(np.atleast_2d(nrm) @ scene.light, 0.0, None)
        flat_rgb[idx] = _albedo(kind, Pp - origin, col) * shade[:, None]
    sky = order[: bounds[1]]
    dsky = np.stack([x.reshape(-1)[sky] for x in d], -1)  # [Ns, 3]
    elev = np.clip(dsky[:, 1] / np.linalg.norm(dsky, axis=1), 0.0, 1.0)[:, None]
    flat_rgb[sky] = (1 - elev) * np.array([0.62, 0.75, 0.95]) + elev * np.array([0.2, 0.4, 0.85])
    rgb8 = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    depth = np.where(valid, best, 0.0).astype(np.float32)
    return {"rgb": rgb8, "depth": depth, "mask": valid, "ids": ids, "points": P}


def render_sequence(seed: int, index: int, frames: int, height: int = 320, width: int = 640,
                    split: str = "train") -> tuple[list[RawFrame], np.ndarray]:
    """Frames ``0..frames-1`` of sequence ``index``: ``(list of RawFrame, c2w poses [T, 4, 4] float64)``."""
    scene = make_scene(seed, index, split)
    out, poses = [], []
    for t in range(frames):
        c2w, K = camera_at(scene, t, height, width)
        r = render_frame(scene, c2w, K, height, width)
        out.append(RawFrame(rgb=r["rgb"], depth=r["depth"], mask=r["mask"], K=K, frame_id=t))
        poses.append(c2w)
    return out, np.stack(poses)


class SyntheticReader(Reader):
    """The procedural source as a :class:`Reader`, so ``data_prep synthetic`` reuses the shard builder.

    Options: ``sequences``, ``frames``, ``seed``, ``height``, ``width``. ``clip_meta`` adds the ground-truth
    camera-to-world ``poses`` (one 4x4 per frame) to each clip's ``meta.json``.
    """

    name = "synthetic"
    metric = True
    video = True
    layout = "procedural (no files)"

    def __init__(self, root: str | Path = ".", split: str = "train", sequences: int = 8, frames: int = 24,
                 seed: int = 0, height: int = 320, width: int = 640) -> None:
        super().__init__(root, split, sequences=sequences, frames=frames, seed=seed, height=height, width=width)
        if sequences < 1 or frames < 1:
            raise ValueError(f"synthetic: --sequences and --frames must be >= 1, got {sequences}, {frames}")
        self.n_sequences, self.n_frames, self.seed = int(sequences), int(frames), int(seed)
        self.height, self.width = int(height), int(width)
        self._scenes: dict[int, Scene] = {}

    def check_layout(self) -> None:
        """Nothing to check: no files are read."""

    def sequences(self) -> list[SequenceRef]:
        return [SequenceRef(f"scene_{i:04d}", list(range(self.n_frames)), True, {"index": i})
                for i in range(self.n_sequences)]

    def _scene(self, index: int) -> Scene:
        if index not in self._scenes:
            self._scenes = {index: make_scene(self.seed, index, self.split)}  # sequences are read in order
        return self._scenes[index]

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        scene = self._scene(seq.extra["index"])
        c2w, K = camera_at(scene, int(frame_id), self.height, self.width)
        r = render_frame(scene, c2w, K, self.height, self.width)
        return RawFrame(rgb=r["rgb"], depth=r["depth"], mask=r["mask"], K=K, frame_id=frame_id)

    def clip_meta(self, seq: SequenceRef, frame_ids: list) -> dict:
        """``{"poses": [c2w 4x4 per frame]}`` (OpenCV camera to world, metres)."""
        scene = self._scene(seq.extra["index"])
        return {"poses": [camera_at(scene, int(f), self.height, self.width)[0].tolist() for f in frame_ids]}


def ensure_synthetic_shards(root: str | Path, sequences: int = 8, frames: int = 24, val_sequences: int = 2,
                            seed: int = 0, height: int = 320, width: int = 640, workers: int = 1) -> Path:
    """Build ``<root>/synthetic`` (train and val splits) unless its shards exist; returns the dataset folder.

    This is what ``python -m data_prep synthetic --out ROOT`` does; the quickstart data config passes it to
    ``ShardDataModule(build_synthetic=...)`` so the shards are built on first use.
    """
    root = Path(root)
    folder = root / "synthetic"
    have_train = any(folder.glob("train-*.tar"))
    have_val = val_sequences <= 0 or any(folder.glob("val-*.tar"))
    if have_train and have_val:
        return folder
    log.info("building the synthetic shards under %s (first use)", folder)
    for split, n in (("train", sequences), ("val", val_sequences)):
        if n <= 0:
            continue
        reader = SyntheticReader(split=split, sequences=n, frames=frames, seed=seed, height=height, width=width)
        build(reader, root, BuildOptions(split=split, height=height, width=width, shard_frames=frames,
                                         workers=workers, progress=False))
    return folder
