"""GTA-SfM (Wang & Shen 2020, Flow-Motion-Depth): one HDF5 per sequence, metric planar depth.

Layout under ``--root``: ``<split>/<sequence>.hdf5`` (``train``: 200 files, ``test``: 19), each holding
``image_i`` (encoded PNG/JPEG bytes, BGR once decoded), ``depth_i`` (float, metres), ``K_i`` (3x3) and
``pose_i`` (4x4) for ``i = 0 .. N-1``.

Conversions:
- depth: as stored (game metres, planar z). Invalid where ``< min_depth`` (1e-5) or ``> max_depth``
  (256, MotionCrafter). **Uncertain:** why MotionCrafter cuts at 256 m is undocumented; it is a parameter.
- K: ``fx = K_i[0,0]``, ``fy = K_i[1,1]``, ``cx = K_i[0,2] + principal_point_offset``,
  ``cy = K_i[1,2] + principal_point_offset``. The file stores the principal point at (W/2, H/2); the default
  offset 0 keeps it as stored (MotionCrafter); -0.5 gives multi_view_stereonet's (W-1)/2.
- Resolution (**uncertain**, 640x480 reported): read from the decoded image.
- One video per HDF5 file, frames in index order; frame ids are the integer ``i`` of the keys.
- Files that cannot be opened while listing are logged and recorded in ``self.skipped`` (path, reason), which
  the build writes to the manifest (``splits.<split>.skipped_inputs``).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import h5py
import numpy as np

from .base import CorruptFrame, RawFrame, Reader, SequenceRef, safe_name
from .io import decode_rgb

log = logging.getLogger(__name__)
_KEY = re.compile(r"^(image|depth|K|pose)_(\d+)$")


class GTASfMReader(Reader):
    name = "gta_sfm"
    metric = True
    video = True
    layout = "<split>/<sequence>.hdf5 with keys image_i (encoded bytes), depth_i, K_i, pose_i"

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        min_depth: float = 1e-5,
        max_depth: float = 256.0,
        principal_point_offset: float = 0.0,
    ) -> None:
        super().__init__(
            root, split, min_depth=min_depth, max_depth=max_depth, principal_point_offset=principal_point_offset
        )
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        self.principal_point_offset = float(principal_point_offset)

    def _files(self) -> list[Path]:
        d = self.root / self.split
        return sorted(p for p in d.iterdir() if p.suffix in (".hdf5", ".h5")) if d.is_dir() else []

    def check_layout(self) -> None:
        self.require(self.root / self.split)
        if not self._files():
            self.require(self.root / self.split / "<sequence>.hdf5")

    def sequences(self) -> list[SequenceRef]:
        seqs = []
        for path in self._files():
            try:
                with h5py.File(path, "r") as f:
                    keys = list(f.keys())
            except OSError as e:
                self.skip_input(path, f"unreadable HDF5: {e}")
                continue
            ids = sorted({int(m.group(2)) for k in keys if (m := _KEY.match(k)) and m.group(1) in ("image", "depth")})
            if ids:
                seqs.append(SequenceRef(name=safe_name(path.stem), frame_ids=ids, extra={"file": path.name}))
        return seqs

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        path = self.root / self.split / seq.extra["file"]
        i = int(frame_id)
        try:
            with h5py.File(path, "r") as f:
                buf = f[f"image_{i}"][()]
                depth = np.asarray(f[f"depth_{i}"][()], dtype=np.float32)
                Km = np.asarray(f[f"K_{i}"][()], dtype=np.float64)
        except (OSError, KeyError) as e:
            raise CorruptFrame(f"{path}: frame {i}: cannot read image_{i}/depth_{i}/K_{i} ({e})") from e
        rgb = decode_rgb(np.asarray(buf), f"{path}:image_{i}")
        if depth.ndim == 3 and depth.shape[-1] == 1:
            depth = depth[..., 0]
        if depth.shape != rgb.shape[:2]:
            raise CorruptFrame(f"{path}: depth_{i} {depth.shape} does not match image_{i} {rgb.shape[:2]}")
        if Km.shape != (3, 3):
            raise CorruptFrame(f"{path}: K_{i} has shape {Km.shape}, expected (3, 3)")
        off = self.principal_point_offset
        K = np.array([Km[0, 0], Km[1, 1], Km[0, 2] + off, Km[1, 2] + off], dtype=np.float64)
        mask = np.isfinite(depth) & (depth >= self.min_depth) & (depth <= self.max_depth)
        return RawFrame(rgb=rgb, depth=depth, mask=mask, K=K, frame_id=i)


READER = GTASfMReader
