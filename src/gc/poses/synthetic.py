"""Procedural test scenes with known cameras: a textured box room, static blocks and a moving ball.

Analytic ray casting (numpy) gives exact planar depth, so point maps, dynamic masks and ground-truth
2D tracks are known exactly; colours are supersampled. World axes follow the camera convention
(x right, y down, z forward at the identity pose). Used by the pose tests and ``benchmarks/poses.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .tracks import Tracks

__all__ = [
    "SyntheticClip", "TRAJECTORIES", "look_at", "make_trajectory", "render_clip", "surface_points", "project_points",
    "gt_tracks", "tracks_from_geometry", "perturb_point_map",
]

ROOM_MIN = np.array([-3.0, -2.0, -3.0])
ROOM_MAX = np.array([3.0, 1.5, 5.0])
BLOCKS = [  # static axis-aligned boxes (min, max)
    (np.array([-2.2, 0.3, 2.2]), np.array([-1.2, 1.5, 3.2])),
    (np.array([1.0, -0.6, 3.0]), np.array([1.8, 1.5, 3.8])),
    (np.array([-0.6, 0.9, 1.4]), np.array([0.4, 1.5, 2.2])),
]
TRAJECTORIES = ("orbit", "forward", "pan", "shake")


@dataclass
class SyntheticClip:
    """Rendered clip: ``frames [T, H, W, 3]`` uint8, ``depth [T, H, W]``, ``point_map [T, H, W, 3]``,
    ``mask [T, H, W]`` (valid), ``dynamic [T, H, W]`` (moving object), ``K [4]``, ``c2w [T, 4, 4]``,
    ``object_centers [T, 3]`` (world) and ``object_radius``."""

    frames: np.ndarray
    depth: np.ndarray
    point_map: np.ndarray
    mask: np.ndarray
    dynamic: np.ndarray
    K: np.ndarray
    c2w: np.ndarray
    object_centers: np.ndarray | None
    object_radius: float


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world ``[4, 4]`` at ``eye`` looking at ``target`` (world y down), ``roll`` in radians."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    P = np.eye(4)
    P[:3, :3] = np.stack([x, y, z], 1)
    P[:3, 3] = eye
    return P


def make_trajectory(name: str, num_frames: int, seed: int = 0, amount: float = 1.0) -> np.ndarray:
    """Camera-to-world poses ``[T, 4, 4]`` of a named motion; ``amount`` scales its extent."""
    s = np.linspace(0.0, 1.0, num_frames)
    rng = np.random.default_rng(seed)
    target0 = np.array([0.0, 0.2, 3.0])
    out = []
    for k, si in enumerate(s):
        if name == "orbit":  # arc of +-18 degrees around the room centre
            a = np.deg2rad(36.0 * amount) * (si - 0.5)
            eye = np.array([0.0, -0.2, 3.0]) + 3.6 * np.array([np.sin(a), 0.0, -np.cos(a)])
            P = look_at(eye, target0)
        elif name == "forward":  # dolly forward with a gentle yaw
            eye = np.array([0.3 * np.sin(2 * np.pi * si), -0.3, -1.8 + 1.6 * amount * si])
            yaw = np.deg2rad(10.0 * amount) * np.sin(np.pi * si)
            P = look_at(eye, eye + np.array([np.sin(yaw), 0.1, np.cos(yaw)]))
        elif name == "pan":  # mostly rotation about a nearly fixed centre
            yaw = np.deg2rad(40.0 * amount) * (si - 0.5)
            pitch = np.deg2rad(6.0) * np.sin(2 * np.pi * si)
            eye = np.array([0.1 * si, -0.1, -0.8])
            d = np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)])
            P = look_at(eye, eye + d, roll=np.deg2rad(3.0) * si)
        elif name == "shake":  # hand-held: smooth random wobble with a slow drift
            if k == 0:
                ph = rng.uniform(0, 2 * np.pi, size=6)
                fr = rng.uniform(0.8, 2.0, size=6)
            w = [np.sin(2 * np.pi * fr[i] * si + ph[i]) for i in range(6)]
            eye = np.array([0.25 * w[0], -0.2 + 0.12 * w[1], -1.2 + 0.8 * amount * si + 0.1 * w[2]])
            tgt = eye + np.array([0.12 * w[3] * amount, 0.1 + 0.08 * w[4] * amount, 1.0])
            P = look_at(eye, tgt, roll=np.deg2rad(4.0 * amount) * w[5])
        else:
            raise ValueError(f"unknown trajectory {name!r}: expected one of {', '.join(TRAJECTORIES)}")
        out.append(P)
    return np.stack(out)  # [T, 4, 4]


class _Texture:
    """Solid texture: random-coloured cubic cells plus smooth value noise, both in 3D."""

    def __init__(self, rng: np.random.Generator, n: int = 64):
        self.n = n
        self.cells = rng.random((n, n, n, 3)).astype(np.float32)
        self.noise = rng.random((n, n, n)).astype(np.float32)

    def __call__(self, p: np.ndarray, cell: float = 0.35, scale: float = 0.18) -> np.ndarray:
        n = self.n
        c = np.floor(p / cell).astype(np.int64) % n
        col = self.cells[c[..., 0], c[..., 1], c[..., 2]]  # [..., 3]
        q = p / scale
        i0 = np.floor(q).astype(np.int64)
        f = (q - i0).astype(np.float32)
        f = f * f * (3 - 2 * f)
        val = np.zeros(p.shape[:-1], np.float32)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    idx = (i0 + np.array([dx, dy, dz])) % n
                    w = (f[..., 0] if dx else 1 - f[..., 0]) * (f[..., 1] if dy else 1 - f[..., 1]) * (f[..., 2] if dz else 1 - f[..., 2])
                    val += w * self.noise[idx[..., 0], idx[..., 1], idx[..., 2]]
        return 0.25 + 0.5 * col * (0.55 + 0.45 * val[..., None])


def _ray_box_inside(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exit distance of rays from inside a box (the room walls)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tb = np.where(d > 0, (hi - o) / d, (lo - o) / d)
    tb = np.where(np.isfinite(tb) & (tb > 0), tb, np.inf)
    return tb.min(-1)


def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Entry distance of rays into a solid box (inf when missed)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tn = np.nanmax(np.minimum(t1, t2), -1)
    tf = np.nanmin(np.maximum(t1, t2), -1)
    return np.where((tn < tf) & (tn > 1e-6), tn, np.inf)


def _ray_sphere(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    oc = o - c
    a = (d * d).sum(-1)
    b = 2 * (oc * d).sum(-1)
    cc = (oc * oc).sum() - r * r
    disc = b * b - 4 * a * cc
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where((disc > 0) & (t > 1e-6), t, np.inf)


def _object_center(k: int, T: int) -> np.ndarray:
    si = k / max(T - 1, 1)
    return np.array([-1.6 + 3.2 * si, 0.1 + 0.3 * np.sin(np.pi * si), 2.4 - 0.4 * si])


def _cast(c2w: np.ndarray, K: np.ndarray, u: np.ndarray, v: np.ndarray, center, radius, tex, tex_obj):
    """Ray-cast pixels ``(u, v)`` -> colour ``[..., 3]``, planar depth ``[...]``, object-hit ``[...]``."""
    fx, fy, cx, cy = K
    dc = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)  # camera ray with z = 1
    d = dc @ c2w[:3, :3].T
    o = c2w[:3, 3]
    t = _ray_box_inside(o, d, ROOM_MIN, ROOM_MAX)
    for lo, hi in BLOCKS:
        t = np.minimum(t, _ray_box(o, d, lo, hi))
    hit_obj = np.zeros(t.shape, bool)
    if center is not None:
        ts = _ray_sphere(o, d, center, radius)
        hit_obj = ts < t
        t = np.where(hit_obj, ts, t)
    p = o + t[..., None] * d
    col = tex(p)
    if center is not None and hit_obj.any():
        col[hit_obj] = tex_obj(p[hit_obj] - center, cell=0.16, scale=0.09)
    return col, t, hit_obj  # t is the planar depth because the camera ray has z = 1


def render_clip(
    trajectory: str | np.ndarray = "orbit",
    num_frames: int = 16,
    height: int = 96,
    width: int = 128,
    fov_deg: float = 60.0,
    moving_object: bool = True,
    seed: int = 0,
    supersample: int = 2,
    amount: float = 1.0,
    blur: float = 0.7,
) -> SyntheticClip:
    """Render a clip of the textured room along ``trajectory`` (a name or ``c2w [T, 4, 4]``).

    Colours average ``supersample^2`` rays per pixel, then a Gaussian of ``blur`` pixels (optics; it also
    removes the aliasing that biases sub-pixel trackers). Depth is exact at pixel centres.
    """
    c2w = make_trajectory(trajectory, num_frames, seed, amount) if isinstance(trajectory, str) else np.asarray(trajectory, float)
    T = c2w.shape[0]
    f = (width / 2.0) / np.tan(np.deg2rad(fov_deg) / 2.0)
    K = np.array([f, f, (width - 1) / 2.0, (height - 1) / 2.0])
    rng = np.random.default_rng(1234)  # the room is the same for every seed
    tex, tex_obj = _Texture(rng), _Texture(np.random.default_rng(99))
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    ss = max(1, int(supersample))
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    radius = 0.6
    frames = np.zeros((T, height, width, 3), np.uint8)
    depth = np.zeros((T, height, width), np.float32)
    dyn = np.zeros((T, height, width), bool)
    centers = np.stack([_object_center(k, T) for k in range(T)]) if moving_object else None
    for k in range(T):
        ctr = centers[k] if moving_object else None
        _, z, hit = _cast(c2w[k], K, u, v, ctr, radius, tex, tex_obj)
        acc = np.zeros((height, width, 3))
        for oy in offs:
            for ox in offs:
                col, _, h2 = _cast(c2w[k], K, u + ox, v + oy, ctr, radius, tex, tex_obj)
                acc += col
                hit = hit | h2
        img = (acc / (ss * ss) * 255.0).astype(np.float32)
        if blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur)
        frames[k] = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        depth[k] = z
        dyn[k] = hit
    fx, fy, cx, cy = K
    xs = (u - cx) / fx
    ys = (v - cy) / fy
    pm = np.stack([xs * depth, ys * depth, depth], -1).astype(np.float32)  # [T, H, W, 3]
    return SyntheticClip(frames, depth, pm, np.isfinite(depth) & (depth > 0), dyn, K, c2w, centers, radius)


def _project(X: np.ndarray, c2w: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``[N, 3]`` -> pixels ``[N, 2]`` and depth ``[N]`` in camera ``c2w``."""
    R, t = c2w[:3, :3], c2w[:3, 3]
    Xc = (X - t) @ R
    z = Xc[:, 2]
    zs = np.where(z > 1e-9, z, 1.0)
    return np.stack([K[0] * Xc[:, 0] / zs + K[2], K[1] * Xc[:, 1] / zs + K[3]], -1), z


def _blank(p: np.ndarray, **kw) -> np.ndarray:
    return np.zeros(p.shape)  # geometry-only casts need no texture


def surface_points(clip: SyntheticClip, frame: int, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact surface hit of pixels ``uv [n, 2]`` in ``frame``: world points ``[n, 3]``, planar depth ``[n]``
    and ``on_object [n]`` (the point belongs to the moving ball)."""
    K = clip.K
    ctr = None if clip.object_centers is None else clip.object_centers[frame]
    _, z, hit = _cast(clip.c2w[frame], K, uv[:, 0], uv[:, 1], ctr, clip.object_radius, _blank, _blank)
    ray = np.stack([(uv[:, 0] - K[2]) / K[0], (uv[:, 1] - K[3]) / K[1], np.ones(len(uv))], -1)
    Xw = (ray * z[:, None]) @ clip.c2w[frame][:3, :3].T + clip.c2w[frame][:3, 3]
    return Xw, z, hit


def project_points(
    clip: SyntheticClip, Xw: np.ndarray, on_object: np.ndarray, seed_frame: int, frame: int
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[n, 2]`` and visibility ``[n]`` in ``frame`` of points ``Xw`` (world, at ``seed_frame``).

    Ball points move with the ball. Visible = in front, inside the image, and the rendered surface there is
    the same point (depth within 1 %, same object).
    """
    T, H, W = clip.depth.shape
    X = np.array(Xw, dtype=np.float64)
    if clip.object_centers is not None:
        X[on_object] += clip.object_centers[frame] - clip.object_centers[seed_frame]
    p, z = _project(X, clip.c2w[frame], clip.K)
    inside = (z > 1e-6) & (p[:, 0] >= 0) & (p[:, 0] <= W - 1) & (p[:, 1] >= 0) & (p[:, 1] <= H - 1)
    _, zr, hit = surface_points(clip, frame, p)
    return p, inside & (np.abs(zr - z) < 0.01 * z) & (hit == on_object)


def gt_tracks(
    clip: SyntheticClip,
    windows: list[tuple[int, int]],
    per_window: int = 200,
    include_dynamic: bool = True,
    seed: int = 0,
) -> Tracks:
    """Exact tracks of surface points seeded at each window's first frame (random valid pixels).

    Static points are fixed in the world; points seeded on the ball move with it. With ``include_dynamic``
    the seeds are uniform over the image, so the ball gets its share of tracks.
    """
    rng = np.random.default_rng(seed)
    T = clip.depth.shape[0]
    parts = []
    for wi, (s, e) in enumerate(windows):
        ok = clip.mask[s] & (include_dynamic | ~clip.dynamic[s])
        ys, xs = np.nonzero(ok)
        pick = rng.choice(len(ys), size=min(per_window, len(ys)), replace=False)
        uv0 = np.stack([xs[pick], ys[pick]], -1).astype(np.float64) + rng.uniform(-0.45, 0.45, (len(pick), 2))
        Xw, z0, on_obj = surface_points(clip, s, uv0)
        keep = np.isfinite(z0) & (include_dynamic | ~on_obj)
        Xw, on_obj = Xw[keep], on_obj[keep]
        xy = np.full((len(Xw), T, 2), np.nan, np.float32)
        vis = np.zeros((len(Xw), T), bool)
        for k in range(s, e):
            xy[:, k], vis[:, k] = project_points(clip, Xw, on_obj, s, k)
        parts.append(Tracks(xy, vis, np.full(len(Xw), wi)))
    return Tracks.concat(parts, T)


def tracks_from_geometry(
    depth: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    c2w: np.ndarray,
    windows: list[tuple[int, int]],
    per_window: int = 200,
    tolerance: float = 0.02,
    seed: int = 0,
) -> Tracks:
    """Tracks of a static scene from its depth maps and cameras (any renderer or dataset).

    ``depth [T, H, W]`` (valid where ``mask``), ``K [T, 4]`` or ``[4]``, ``c2w [T, 4, 4]``. Points are
    seeded at random valid pixel centres of each window's first frame and projected into its frames; a
    projection is visible when the depth there (nearest pixel) agrees within ``tolerance`` (relative).
    """
    rng = np.random.default_rng(seed)
    T, H, W = depth.shape
    K = np.broadcast_to(np.asarray(K, np.float64).reshape(-1, 4), (T, 4))
    parts = []
    for wi, (s, e) in enumerate(windows):
        ys, xs = np.nonzero(mask[s])
        pick = rng.choice(len(ys), size=min(per_window, len(ys)), replace=False)
        y, x = ys[pick], xs[pick]
        z = depth[s][y, x].astype(np.float64)
        fx, fy, cx, cy = K[s]
        Xc = np.stack([(x - cx) / fx * z, (y - cy) / fy * z, z], -1)
        Xw = Xc @ c2w[s][:3, :3].T + c2w[s][:3, 3]
        xy = np.full((len(pick), T, 2), np.nan, np.float32)
        vis = np.zeros((len(pick), T), bool)
        for k in range(s, e):
            p, zk = _project(Xw, c2w[k], K[k])
            inside = (zk > 1e-6) & (p[:, 0] >= 0) & (p[:, 0] <= W - 1) & (p[:, 1] >= 0) & (p[:, 1] <= H - 1)
            xi = np.clip(np.rint(p[:, 0]).astype(int), 0, W - 1)
            yi = np.clip(np.rint(p[:, 1]).astype(int), 0, H - 1)
            zr = depth[k][yi, xi]
            xy[:, k] = p
            vis[:, k] = inside & mask[k][yi, xi] & (np.abs(zr - zk) < tolerance * zk)
        parts.append(Tracks(xy, vis, np.full(len(pick), wi)))
    return Tracks.concat(parts, T)


def perturb_point_map(
    point_map: np.ndarray, depth_noise: float = 0.0, flicker: float = 0.0, smooth: int = 0, seed: int = 0
) -> np.ndarray:
    """Noisy copy of ``point_map [T, H, W, 3]``: each point scaled along its ray (x, y, z together).

    ``depth_noise``: std of a multiplicative per-pixel log-normal factor (optionally box-blurred over
    ``smooth`` pixels, i.e. low-frequency warping); ``flicker``: std of one multiplicative factor per frame.
    """
    rng = np.random.default_rng(seed)
    T, H, W, _ = point_map.shape
    n = rng.standard_normal((T, H, W)) * depth_noise
    if smooth > 1 and depth_noise > 0:
        n = np.stack([cv2.blur(x, (smooth, smooth)) for x in n])
        n *= depth_noise / max(n.std(), 1e-12)
    f = rng.standard_normal((T, 1, 1)) * flicker
    return (point_map * np.exp(n + f)[..., None]).astype(np.float32)
