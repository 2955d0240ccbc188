"""DDAD validation split (CAMERA_01 + LiDAR depth) as released by ``gen_ddad_video.py``.

Reading DDAD needs TRI's ``dgp`` library (not on PyPI under that name: the PyPI package ``dgp`` is an
unrelated project). Install it from source, ``pip install git+https://github.com/TRI-ML/dgp.git``, or
clone it and pass ``--dgp-root /path/to/dgp`` (the release adds its ``dgp`` submodule to ``sys.path`` the
same way). ``--root`` is the ``ddad_train_val`` folder holding ``ddad.json``.

All access to dgp goes through :class:`DgpSource`, a small adapter: ``scenes()`` gives
``{scene_index: [sample indices]}`` from ``SynchronizedSceneDataset.dataset_item_index`` and
``datum(scene, sample)`` gives the dict of ``get_datum_data(scene, sample, "camera_01")``: ``rgb`` (PIL
or array, 1936x1216), ``depth`` (float32 ``[H, W]``, 0 = no LiDAR return; dgp projects the points with
truncated pixel coordinates and no z-buffer) and ``intrinsics`` (3x3). Any object with these two methods
can stand in for it (tests use a mock).

Every val scene is one clip with all its samples; scenes are ordered by ``str(index)`` (string sort, as
released) and written under ``val/<index>/``. Invalid: depth < 1e-5. Centre crop 1152x1920.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Protocol

import numpy as np

from data_prep.readers.base import CorruptFrame, LayoutError

from .common import BenchmarkBuilder, Clip, GTFrame, fill_invalid

DGP_INSTALL = (
    "DDAD needs TRI's dgp library: pip install git+https://github.com/TRI-ML/dgp.git "
    "(or clone it and pass --dgp-root PATH); note that the PyPI package named 'dgp' is unrelated"
)


class DDADSource(Protocol):
    """What the builder needs from a DDAD reader."""

    def scenes(self) -> dict[int, list[int]]: ...

    def datum(self, scene: int, sample: int) -> dict: ...


class DgpSource:
    """:class:`DDADSource` backed by ``dgp.datasets.SynchronizedSceneDataset`` (released arguments)."""

    def __init__(self, root: str | Path, json_name: str = "ddad.json", split: str = "val",
                 dgp_root: str | Path | None = None) -> None:
        if dgp_root is not None and str(dgp_root) not in sys.path:
            sys.path.append(str(dgp_root))
        try:
            from dgp.datasets import SynchronizedSceneDataset
        except ImportError as e:
            raise LayoutError(f"ddad: cannot import dgp.datasets.SynchronizedSceneDataset ({e}). {DGP_INSTALL}") from e
        scene_json = Path(root) / json_name
        if not scene_json.exists():
            raise LayoutError(f"ddad: expected the dataset JSON {scene_json} (--ddad-json names it)")
        self.dataset = SynchronizedSceneDataset(
            str(scene_json), datum_names=("CAMERA_01", "lidar"), generate_depth_from_datum="lidar", split=split
        )

    def scenes(self) -> dict[int, list[int]]:
        out: dict[int, list[int]] = {}
        for scene_idx, sample_idx, _datum_names in self.dataset.dataset_item_index:
            out.setdefault(int(scene_idx), []).append(int(sample_idx))
        return out

    def datum(self, scene: int, sample: int) -> dict:
        return self.dataset.get_datum_data(scene, sample, "camera_01")


def frame_from_datum(datum: dict, what: str) -> GTFrame:
    """A dgp camera datum (``rgb``, ``depth``, ``intrinsics``) -> :class:`GTFrame` (released conventions)."""
    for key in ("rgb", "depth", "intrinsics"):
        if key not in datum or datum[key] is None:
            raise CorruptFrame(f"{what}: datum has no {key!r} (keys: {sorted(datum)})")
    rgb = np.array(datum["rgb"]).astype(np.uint8)
    rgb = np.tile(rgb[..., None], (1, 1, 3)) if rgb.ndim == 2 else rgb[..., :3]
    depth = np.array(datum["depth"], dtype=np.float32)
    if depth.ndim != 2 or depth.shape != rgb.shape[:2]:
        raise CorruptFrame(f"{what}: depth {depth.shape} does not match RGB {rgb.shape[:2]}")
    intr = np.asarray(datum["intrinsics"], dtype=np.float64)
    if intr.shape != (3, 3):
        raise CorruptFrame(f"{what}: intrinsics must be 3x3, got {intr.shape}")
    depth, disp, valid = fill_invalid(depth, depth < 1e-5)
    K = (float(intr[0, 0]), float(intr[1, 1]), float(intr[0, 2]), float(intr[1, 2]))
    return GTFrame(np.ascontiguousarray(rgb), depth, disp, valid, K, source=what)


class DDAD(BenchmarkBuilder):
    name = "ddad"
    layout = "ddad_train_val/ddad.json (read with TRI's dgp)"
    crop = (1152, 1920)
    video_quality = 9
    macro_block_size = None  # the release leaves imageio's default (16); 1152x1920 is a multiple of it

    def __init__(self, root, source: DDADSource | None = None, json_name: str = "ddad.json",
                 dgp_root: str | None = None, **options) -> None:
        super().__init__(root, json_name=json_name, dgp_root=dgp_root, **options)
        self._source = source

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("ddad")
        g.add_argument("--ddad-json", default="ddad.json", help="dataset JSON inside --root (released: ddad.json)")
        g.add_argument("--dgp-root", default=None, help="folder holding TRI's dgp package, added to sys.path")

    @classmethod
    def options_from_args(cls, args: argparse.Namespace) -> dict:
        return {"json_name": args.ddad_json, "dgp_root": args.dgp_root}

    @property
    def source(self) -> DDADSource:
        if self._source is None:
            self._source = DgpSource(self.root, self.options["json_name"], dgp_root=self.options["dgp_root"])
        return self._source

    def check_layout(self) -> None:
        self.source  # noqa: B018 (opens dgp: raises LayoutError with install advice when it is missing)

    def clips(self) -> list[Clip]:
        scenes = self.source.scenes()
        by_name = {str(k): v for k, v in scenes.items()}
        return [Clip(f"val/{name}", [(int(name), s) for s in by_name[name]]) for name in sorted(by_name)]

    def load_frame(self, clip: Clip, item: tuple[int, int]) -> GTFrame:
        scene, sample = item
        return frame_from_datum(self.source.datum(scene, sample), f"ddad scene {scene} sample {sample}")


BUILDER = DDAD
