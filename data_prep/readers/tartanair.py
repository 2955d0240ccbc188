"""TartanAir v1 (Wang et al. 2020): AirSim drone/handheld trajectories in 30 environments, metric, video.

Layout (``--root`` holds the environments; a doubled ``<env>/<env>/`` from unzipping is accepted)::

    <root>/<env>/<Easy|Hard>/<Pxxx>/image_left/FFFFFF_left.png          8-bit RGB, 640x480
                                    depth_left/FFFFFF_left_depth.npy    float32 metres, planar z

One video per ``<env>/<level>/<Pxxx>`` trajectory (``levels`` selects Easy and/or Hard; ``camera`` picks
``left``, default, or ``right``). Intrinsics are constant: ``fx = fy = 320, cx = 320, cy = 240`` at 640x480
(``intrinsics``, ``image_size``); a frame of another size raises :class:`CorruptFrame` rather than receive
wrong intrinsics. Sky: the depth holds very large values (about 1e4); ``sky_threshold`` (default 1000 m,
CUT3R's ``>= 1000``; MotionCrafter uses ``> 1000``) marks ``depth >= sky_threshold`` invalid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .base import CorruptFrame, RawFrame, Reader, SequenceRef, option_names, safe_name
from .files import numbered_files
from .io import read_rgb


class TartanAirReader(Reader):
    name = "tartanair"
    metric = True
    video = True
    layout = "<root>/<env>/<Easy|Hard>/<Pxxx>/{image_left/FFFFFF_left.png, depth_left/FFFFFF_left_depth.npy}"

    def __init__(
        self,
        root,
        split: str = "train",
        camera: str = "left",
        levels: str | tuple[str, ...] = ("Easy", "Hard"),
        sky_threshold: float = 1000.0,
        intrinsics: tuple[float, float, float, float] = (320.0, 320.0, 320.0, 240.0),
        image_size: tuple[int, int] = (480, 640),
    ) -> None:
        levels = option_names(levels)
        super().__init__(root, split, camera=camera, levels=list(levels), sky_threshold=float(sky_threshold),
                         intrinsics=[float(x) for x in intrinsics], image_size=[int(x) for x in image_size])
        self.camera = camera
        self.levels = levels
        self.sky_threshold = float(sky_threshold)
        self.K = np.asarray(self.options["intrinsics"], dtype=np.float64)
        self.image_size = tuple(self.options["image_size"])

    def _trajectories(self) -> list[Path]:
        found = set()
        if self.root.is_dir():
            for level in self.levels:
                for pattern in (f"*/{level}/*", f"*/*/{level}/*", f"{level}/*"):
                    for p in self.root.glob(pattern):
                        parts = p.relative_to(self.root).parts
                        # <env>/<env>/ only when doubled by unzipping: a parent of the dataset is not a root
                        if (p / f"image_{self.camera}").is_dir() and (len(parts) != 4 or parts[0] == parts[1]):
                            found.add(p)
        return sorted(found, key=lambda p: p.relative_to(self.root).as_posix())

    def check_layout(self) -> None:
        self.require(self.root)
        trajs = self._trajectories()
        if not trajs:
            raise self.layout_error(self.root / f"<env>/{self.levels[0] if self.levels else 'Easy'}/<Pxxx>/image_{self.camera}",
                               "no trajectory folder")
        for t in trajs:
            self.require(t / f"depth_{self.camera}")

    def sequences(self) -> list[SequenceRef]:
        self.check_layout()
        seqs = []
        c = self.camera
        for t in self._trajectories():
            frames = numbered_files(t / f"image_{c}", rf"(\d+)_{c}\.png")
            if not frames:
                self.skip_input(t / f"image_{c}", f"no NNNNNN_{c}.png frame")
            else:
                digits = len(next(iter(frames.values()))) - len(f"_{c}.png")
                name = t.relative_to(self.root).as_posix()
                ids = sorted({*frames, *numbered_files(t / f"depth_{c}", rf"(\d+)_{c}_depth\.npy")})
                seqs.append(SequenceRef(safe_name(name), ids, True, {"dir": str(t), "digits": digits}))
        return seqs

    def load_frame(self, seq: SequenceRef, frame_id) -> RawFrame:
        t, c = Path(seq.extra["dir"]), self.camera
        num = f"{int(frame_id):0{seq.extra['digits']}d}"
        rgb_path = t / f"image_{c}" / f"{num}_{c}.png"
        rgb = read_rgb(rgb_path)
        if rgb.shape[:2] != self.image_size:
            raise CorruptFrame(f"{rgb_path}: size {rgb.shape[:2]} but the constant intrinsics are for {self.image_size}")
        depth_path = t / f"depth_{c}" / f"{num}_{c}_depth.npy"
        try:
            depth = np.load(depth_path).astype(np.float32)  # [H, W] metres
        except (OSError, ValueError, EOFError) as e:  # EOFError: an empty file
            raise CorruptFrame(f"{depth_path}: cannot read .npy ({e})") from e
        if depth.ndim != 2:
            raise CorruptFrame(f"{depth_path}: depth has shape {depth.shape}, expected [H, W]")
        mask = np.isfinite(depth) & (depth > 0) & (depth < self.sky_threshold)
        return RawFrame(rgb, depth, mask, self.K.copy(), frame_id)


READER = TartanAirReader
