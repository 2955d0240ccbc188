"""Point-map ``.npz`` in the released format, written frame chunk by frame chunk.

The released ``run.py`` writes ``np.savez(<name>.npz, point_map=float16 [T, H, W, 3], mask=bool [T, H, W])``.
:class:`StreamingNpzWriter` produces the same file (an uncompressed zip of ``point_map.npy`` and ``mask.npy``,
readable with ``np.load`` alone) without holding the video in memory: the arrays are memory-mapped ``.npy``
files in a staging folder next to the output (:mod:`gcrafter.export.staging`; the zip is built there too),
zipped when every frame has been written, and the ``.npz`` appears atomically (a crash never leaves a
truncated output; a killed run's staging folder is removed by the next run). Extra small arrays (``intrinsics [T, 4]``,
``nf [T, 2]``, ``focal [T]``) are stored alongside.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .staging import StagingDir

__all__ = ["StreamingNpzWriter", "iter_npz_rows", "npz_is_complete", "read_npz_header"]


class StreamingNpzWriter:
    """``with StreamingNpzWriter(path, T, H, W) as w: w.write(start, points, mask); w.add_array(k, a)``."""

    def __init__(self, path: str | Path, num_frames: int, height: int, width: int, compress: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.shape = (num_frames, height, width)
        self.compress = compress
        self._staging = StagingDir(self.path.parent, self.path.stem)
        self._tmp = self._staging.path
        self.point_map = np.lib.format.open_memmap(self._tmp / "point_map.npy", "w+", np.float16, (*self.shape, 3))
        self.mask = np.lib.format.open_memmap(self._tmp / "mask.npy", "w+", np.bool_, self.shape)
        self._written = np.zeros(num_frames, dtype=bool)
        self._extras: dict[str, np.ndarray] = {}
        self.closed = False

    def write(self, start: int, points, mask) -> None:
        """Frames ``[start, start + n)``: ``points [n, H, W, 3]`` (cast to float16), ``mask [n, H, W]``."""
        points = np.asarray(points)
        mask = np.asarray(mask)
        n = points.shape[0]
        if points.shape[1:] != (*self.shape[1:], 3) or mask.shape != (n, *self.shape[1:]):
            raise ValueError(f"{self.path}: chunk points {points.shape} / mask {mask.shape} do not match "
                             f"[n, {self.shape[1]}, {self.shape[2]}, 3]")
        if start < 0 or start + n > self.shape[0]:
            raise ValueError(f"{self.path}: frames [{start}, {start + n}) outside [0, {self.shape[0]})")
        self.point_map[start : start + n] = points.astype(np.float16)
        self.mask[start : start + n] = mask.astype(np.bool_)
        self._written[start : start + n] = True

    def add_array(self, name: str, array) -> None:
        """A small extra array stored as ``<name>.npy`` in the archive."""
        if name in ("point_map", "mask"):
            raise ValueError(f"{name!r} is written with write()")
        self._extras[name] = np.asarray(array)

    def close(self) -> Path:
        """Zip the arrays into ``path`` (atomically) and remove the temporary folder."""
        if self.closed:
            return self.path
        missing = np.flatnonzero(~self._written)
        if missing.size:
            self.abort()
            raise RuntimeError(f"{self.path}: {missing.size} frames were never written (first: {int(missing[0])})")
        self.point_map.flush()
        self.mask.flush()
        partial = self._tmp / (self.path.name + ".partial")
        comp = zipfile.ZIP_DEFLATED if self.compress else zipfile.ZIP_STORED
        with zipfile.ZipFile(partial, "w", compression=comp, allowZip64=True) as zf:
            zf.write(self._tmp / "point_map.npy", arcname="point_map.npy")
            zf.write(self._tmp / "mask.npy", arcname="mask.npy")
            for name, arr in self._extras.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, arr, allow_pickle=False)
        del self.point_map, self.mask
        os.replace(partial, self.path)
        self._staging.remove()
        self.closed = True
        return self.path

    def abort(self) -> None:
        """Drop everything written so far (no output file)."""
        self.closed = True
        for attr in ("point_map", "mask"):
            if hasattr(self, attr):
                delattr(self, attr)
        self._staging.remove()

    def __enter__(self) -> StreamingNpzWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _read_npy_header(f) -> tuple[tuple[int, ...], bool, np.dtype]:
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(f)
    return np.lib.format.read_array_header_2_0(f)


def read_npz_header(path: str | Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """``{name: (shape, dtype)}`` of every array in an ``.npz`` without loading the data."""
    out = {}
    with zipfile.ZipFile(path) as zf:
        for name in zf.namelist():
            if not name.endswith(".npy"):
                continue
            with zf.open(name) as f:
                shape, _, dtype = _read_npy_header(f)
            out[name[:-4]] = (shape, dtype)
    return out


def iter_npz_rows(path: str | Path, key: str, rows: int = 1) -> Iterator[np.ndarray]:
    """Consecutive slices ``[<= rows, ...]`` along the first axis of array ``key`` of an ``.npz`` (stored or
    deflated), read from the archive as they are needed: memory stays at one slice. A damaged archive (bad
    CRC, broken deflate stream, cut file) raises :class:`ValueError` naming the file and the key (a bad CRC
    shows at the last row, when the whole array has been read)."""
    with zipfile.ZipFile(path) as zf:
        if f"{key}.npy" not in zf.namelist():
            raise KeyError(f"{path}: no array {key!r}")
        with zf.open(f"{key}.npy") as f:
            try:
                shape, fortran, dtype = _read_npy_header(f)
            except (zipfile.BadZipFile, zlib.error, EOFError) as e:
                raise ValueError(f"{path}: array {key!r} is damaged ({e}; found reading its header)") from e
            if dtype.hasobject:
                raise ValueError(f"{path}: array {key!r} holds Python objects; expected numbers")
            if fortran and len(shape) > 1:
                raise ValueError(f"{path}: array {key!r} is Fortran-ordered; expected C order")
            if not shape:
                yield np.frombuffer(f.read(dtype.itemsize), dtype).reshape(())
                return
            row_shape = tuple(shape[1:])
            row_bytes = int(np.prod(row_shape, dtype=np.int64)) * dtype.itemsize
            for start in range(0, shape[0], rows):
                n = min(rows, shape[0] - start)
                try:
                    buf = f.read(n * row_bytes)
                except (zipfile.BadZipFile, zlib.error, EOFError) as e:
                    raise ValueError(f"{path}: array {key!r} is damaged ({e}; found reading row {start})") from e
                if len(buf) != n * row_bytes:
                    raise ValueError(f"{path}: array {key!r} is truncated (rows from {start} on are missing)")
                yield np.frombuffer(buf, dtype).reshape(n, *row_shape)


def npz_is_complete(path: str | Path, num_frames: int | None = None) -> bool:
    """True for a readable point-map ``.npz`` with ``point_map [T, H, W, 3]`` and a matching ``mask [T, H, W]``."""
    try:
        hdr = read_npz_header(path)
    except (OSError, zipfile.BadZipFile, ValueError):
        return False
    if "point_map" not in hdr or "mask" not in hdr:
        return False
    pm, mk = hdr["point_map"][0], hdr["mask"][0]
    if len(pm) != 4 or pm[-1] != 3 or tuple(pm[:3]) != tuple(mk):
        return False
    return num_frames is None or pm[0] == num_frames
