"""SYNTHIA-SEQS (Ros et al. 2016): synthetic driving sequences, metric, video.

Layout (``--root`` holds the ``SYNTHIA-SEQS-*`` folders, directly or in ``Synthia-Video-Sequence/``, or is
one such folder)::

    <root>/SYNTHIA-SEQS-01-SUMMER/RGB/Stereo_Left/Omni_{F,B,L,R}/FFFFFF.png     8-bit RGB, 1280x760
                                  Depth/Stereo_Left/Omni_X/FFFFFF.png           uint16 x 3 identical channels, cm
                                  CameraParams/intrinsics.txt                   non-empty lines: f, cx, cy, baseline

Every ``(sequence, stereo camera, Omni direction)`` folder is one video (MotionCrafter uses all four Omni
directions); ``stereo`` picks ``Stereo_Left`` (default) or ``Stereo_Right``. ``.rar`` archives are ignored.
Depth: channel 0 / 100 -> metres, planar z (as MotionCrafter uses it). Invalid: raw 0 and raw >= 64000
(``invalid_raw``, >= 640 m: sky and far, MotionCrafter's threshold). Intrinsics: ``fx = fy = f`` (532.740352,
cx 640, cy 380 in the release) read from ``CameraParams/intrinsics.txt``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import CorruptFrame, RawFrame, Reader, SequenceRef, safe_name
from .files import check_principal_point, numbered_files, read_numbers
from .io import read_png_uint16, read_rgb


class SynthiaReader(Reader):
    name = "synthia"
    metric = True
    video = True
    layout = (
        "<root>/SYNTHIA-SEQS-XX-<WEATHER>/{RGB,Depth}/Stereo_Left/Omni_{F,B,L,R}/FFFFFF.png "
        "+ CameraParams/intrinsics.txt"
    )

    def __init__(self, root, split: str = "train", stereo: str = "Stereo_Left", invalid_raw: int = 64000) -> None:
        super().__init__(root, split, stereo=stereo, invalid_raw=int(invalid_raw))
        self.stereo = stereo
        self.invalid_raw = int(invalid_raw)
        self._intrinsics: dict[str, np.ndarray] = {}

    def _sequence_dirs(self) -> list[Path]:
        if self.root.name.startswith("SYNTHIA-SEQS") and (self.root / "RGB").is_dir():
            return [self.root]
        for base in (self.root, self.root / "Synthia-Video-Sequence"):
            if base.is_dir():
                dirs = sorted(p for p in base.iterdir() if p.is_dir() and p.name.startswith("SYNTHIA-SEQS"))
                if dirs:
                    return dirs
        return []

    def check_layout(self) -> None:
        self.require(self.root)
        dirs = self._sequence_dirs()
        if not dirs:
            raise self.layout_error(self.root / "SYNTHIA-SEQS-XX-<WEATHER>", "no sequence folder")
        for d in dirs:
            self.require(d / "RGB" / self.stereo, d / "Depth" / self.stereo, d / "CameraParams" / "intrinsics.txt")

    def sequences(self) -> list[SequenceRef]:
        self.check_layout()
        seqs = []
        for d in self._sequence_dirs():
            for omni in sorted(p.name for p in (d / "RGB" / self.stereo).iterdir() if p.is_dir()):
                frames = numbered_files(d / "RGB" / self.stereo / omni, r"(\d+)\.png")
                if not frames:
                    self.skip_input(d / "RGB" / self.stereo / omni, "no NNNNNN.png frame")
                else:
                    digits = len(next(iter(frames.values()))) - len(".png")
                    extra = {"dir": str(d), "camera": f"{self.stereo}/{omni}", "digits": digits}
                    ids = sorted({*frames, *numbered_files(d / "Depth" / self.stereo / omni, r"(\d+)\.png")})
                    seqs.append(SequenceRef(safe_name(f"{d.name}/{self.stereo}/{omni}"), ids, True, extra))
        return seqs

    def _K(self, d: Path) -> np.ndarray:
        path = d / "CameraParams" / "intrinsics.txt"
        K = self._intrinsics.get(str(path))
        if K is None:
            rows = read_numbers(path)
            if len(rows) < 3 or any(len(r) != 1 for r in rows[:3]):
                raise CorruptFrame(f"{path}: expected non-empty lines 'focal', 'cx', 'cy'[, 'baseline'], got {rows}")
            f, cx, cy = rows[0][0], rows[1][0], rows[2][0]
            K = self._intrinsics[str(path)] = np.array([f, f, cx, cy], dtype=np.float64)
        return K

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        d = Path(seq.extra["dir"])
        name = f"{int(frame_id):0{seq.extra['digits']}d}.png"
        rgb = read_rgb(d / "RGB" / seq.extra["camera"] / name)
        raw = read_png_uint16(d / "Depth" / seq.extra["camera"] / name)
        if raw.ndim == 3:
            raw = raw[..., 0]  # [H, W]; the 3 channels are identical
        mask = (raw > 0) & (raw < self.invalid_raw)
        depth = raw.astype(np.float32) / 100.0  # [H, W] metres
        K = self._K(d).copy()
        check_principal_point(K, rgb.shape, f"{d / 'RGB' / seq.extra['camera'] / name} (K of {d}/CameraParams/intrinsics.txt)")
        return RawFrame(rgb, depth, mask, K, frame_id)


READER = SynthiaReader
