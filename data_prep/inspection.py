"""Statistics and a contact sheet of schema-v1 shard sets (``python -m data_prep inspect PATH``).

Every unreadable shard (tar error, stale member index), every shard that is not as ``manifest.json`` lists it
(missing, another size; with ``verify`` another SHA-256) and every unreadable member found is named in
``DatasetStats.unreadable``; the sheet is drawn from samples whose first frame decodes. ``verify=True``
also reads and decodes every member of every sample (each read is CRC-checked against the member index).
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from data_prep.shards.manifest import read_manifest, record_mismatch
from gcrafter.data.codec import decode_depth_png, decode_rgb_jpeg, member
from gcrafter.data.decode import decode_window, sample_meta
from gcrafter.data.tario import member_bytes, tar_samples

__all__ = ["DatasetStats", "contact_sheet", "dataset_dirs", "inspect_dataset", "manifest_mismatches", "render_sheet"]


def dataset_dirs(path: str | Path) -> list[Path]:
    """``path`` itself if it holds shards, else its sub-folders that do; ``FileNotFoundError`` if none."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: not a directory (expected a shard set or a root of shard sets)")
    if any(path.glob("*.tar")):
        return [path]
    dirs = sorted(d for d in path.iterdir() if d.is_dir() and any(d.glob("*.tar")))
    if not dirs:
        raise FileNotFoundError(f"{path}: no *.tar shards in it or its sub-folders; build some with "
                                f"`python -m data_prep synthetic --out {path}`")
    return dirs


def command_dataset_dirs(path: str | Path) -> list[Path] | None:
    """:func:`dataset_dirs` of a command's ``PATH`` argument; ``None`` after printing why there are none
    (the command then exits 2)."""
    try:
        return dataset_dirs(path)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None


def _summary(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return (math.nan, math.nan, math.nan)
    a = np.asarray(values, dtype=np.float64)
    return float(a.min()), float(np.median(a)), float(a.max())


@dataclass
class DatasetStats:
    """What :func:`inspect_dataset` found in one dataset folder."""

    name: str
    shards: Counter = field(default_factory=Counter)  # per split
    samples: Counter = field(default_factory=Counter)
    frames: Counter = field(default_factory=Counter)
    resolutions: Counter = field(default_factory=Counter)
    clip_lengths: list[int] = field(default_factory=list)
    dmin: list[float] = field(default_factory=list)
    dmax: list[float] = field(default_factory=list)
    fx: list[float] = field(default_factory=list)
    fy: list[float] = field(default_factory=list)
    cx_off: list[float] = field(default_factory=list)  # cx - (W - 1) / 2
    cy_off: list[float] = field(default_factory=list)
    fov_x: list[float] = field(default_factory=list)  # degrees
    metric: Counter = field(default_factory=Counter)
    video: Counter = field(default_factory=Counter)
    with_priors: int = 0
    broken: Counter = field(default_factory=Counter)
    unreadable: list[str] = field(default_factory=list)  # "<shard>[ <key>.<member>]: reason", one per problem
    manifest: dict | None = None

    def rows(self) -> list[tuple[str, str]]:
        def fmt(v):
            lo, mid, hi = _summary(v)
            return f"{lo:.4g} / {mid:.4g} / {hi:.4g}"

        splits = ", ".join(f"{s}: {self.shards[s]} shards, {self.samples[s]} samples, {self.frames[s]} frames"
                           for s in sorted(self.shards))
        out = [
            ("splits", splits or "none"),
            ("resolution (HxW)", ", ".join(f"{h}x{w} ({n} samples)" for (h, w), n in sorted(self.resolutions.items()))),
            ("clip length min/median/max", fmt(self.clip_lengths)),
            ("depth range dmin min/median/max", fmt(self.dmin)),
            ("depth range dmax min/median/max", fmt(self.dmax)),
            ("fx px min/median/max", fmt(self.fx)),
            ("fy px min/median/max", fmt(self.fy)),
            ("cx - (W-1)/2 px min/median/max", fmt(self.cx_off)),
            ("cy - (H-1)/2 px min/median/max", fmt(self.cy_off)),
            ("horizontal FoV deg min/median/max", fmt(self.fov_x)),
            ("metric / video", f"{dict(self.metric)} / {dict(self.video)}"),
            ("samples with priors", str(self.with_priors)),
            ("unreadable shards/samples/members", str(sum(self.broken.values())) +
             (f" {dict(self.broken)}" if self.broken else "")),
        ]
        if self.manifest:
            sk = self.manifest.get("skipped", {})
            out.append(("manifest: skipped frames at build", f"{sk.get('total', 0)} {sk.get('reasons', {})}"))
        return out


def _handler(stats: DatasetStats, shard: Path):
    def handler(exn: Exception) -> bool:
        stats.broken[type(exn).__name__] += 1
        stats.unreadable.append(f"{shard}: {type(exn).__name__}: {exn.args[0] if exn.args else exn}")
        return True

    return handler


_DECODERS = {"rgb.jpg": decode_rgb_jpeg, "depth.png": decode_depth_png, "prior.png": decode_depth_png}


def unreadable_members(sample: dict, positions) -> list[str]:
    """``"<key>.<member>: reason"`` for each member of frames ``positions`` that is missing or does not decode."""
    out = []
    for p in positions:
        for kind, decode in _DECODERS.items():
            name = member(p, kind)
            if name not in sample:
                if kind != "prior.png":
                    out.append(f"{sample['__key__']}.{name}: missing")
                continue
            try:
                decode(member_bytes(sample[name]))
            except Exception as exc:  # named in the report, never fatal
                out.append(f"{sample['__key__']}.{name}: {type(exc).__name__}: {exc}")
    return out


def manifest_mismatches(folder: Path, manifest: dict | None, verify: bool = False) -> list[str]:
    """:func:`record_mismatch` of each shard the manifest lists (the SHA-256 only with ``verify``)."""
    paths = [(folder / str(rec.get("name")), rec) for rec in (manifest or {}).get("shards", [])]
    found = ((path, record_mismatch(path, rec, verify)) for path, rec in paths)
    return [f"{path}: {why}" for path, why in found if why is not None]


def inspect_dataset(folder: str | Path, keep_samples: int = 4, verify: bool = False) -> tuple[DatasetStats, list[dict]]:
    """Read every ``meta.json`` of a dataset folder; returns the statistics and up to ``keep_samples`` raw
    samples spread over the shards whose first frame decodes (for the contact sheet). ``verify``: also read
    and decode every member."""
    folder = Path(folder)
    stats = DatasetStats(folder.name)
    try:
        stats.manifest = read_manifest(folder)
    except ValueError as exc:  # a damaged manifest.json is named; the shards are still read
        stats.broken["manifest"] += 1
        stats.unreadable.append(str(exc))
    for problem in manifest_mismatches(folder, stats.manifest, verify):
        stats.broken["not as in manifest"] += 1
        stats.unreadable.append(problem)
    shards = sorted(folder.glob("*.tar"))
    per_shard = max(1, math.ceil(keep_samples / max(len(shards), 1)))
    kept: list[dict] = []
    for shard in shards:
        split = shard.name.rsplit("-", 1)[0]
        stats.shards[split] += 1
        taken = 0
        for sample in tar_samples([{"url": str(shard)}], _handler(stats, shard)):
            try:
                meta = sample_meta(sample)
            except Exception as exc:  # counted, named, reported in the table
                stats.broken[type(exc).__name__] += 1
                stats.unreadable.append(f"{shard} {sample.get('__key__')}.meta.json: {type(exc).__name__}: {exc}")
                continue
            n, H, W = len(meta["frame_ids"]), int(meta["height"]), int(meta["width"])
            stats.samples[split] += 1
            stats.frames[split] += n
            stats.resolutions[(H, W)] += 1
            stats.clip_lengths.append(n)
            stats.dmin.append(meta["depth_range"][0])
            stats.dmax.append(meta["depth_range"][1])
            for fx, fy, cx, cy in meta["K"]:
                stats.fx.append(fx)
                stats.fy.append(fy)
                stats.cx_off.append(cx - (W - 1) / 2)
                stats.cy_off.append(cy - (H - 1) / 2)
                stats.fov_x.append(math.degrees(2 * math.atan(W / (2 * fx))))
            stats.metric[bool(meta["metric"])] += 1
            stats.video[bool(meta["video"])] += 1
            stats.with_priors += "prior" in meta
            want = taken < per_shard and len(kept) < keep_samples
            bad = unreadable_members(sample, range(n) if verify else [0] if want else [])
            if want and not any(b.startswith(f"{sample['__key__']}.000.") for b in bad):
                try:
                    decode_window(sample, [0])  # what the sheet draws
                    kept.append(sample)
                    taken += 1
                except Exception as exc:  # e.g. a frame whose size disagrees with meta.json
                    bad.append(f"{sample['__key__']} frame 0: {type(exc).__name__}: {exc}")
            if bad:
                stats.broken["unreadable member"] += len(bad)
                stats.unreadable.extend(f"{shard} {b}" for b in bad)
    return stats, kept


def _colorize(depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Depth ``[H, W]`` -> BGR turbo colour map of disparity (near = red), invalid black."""
    out = np.zeros(depth.shape + (3,), np.uint8)
    if mask.any():
        disp = np.where(mask, 1.0 / np.maximum(depth, 1e-6), 0.0)
        lo, hi = np.percentile(disp[mask], [1, 99])
        norm = np.clip((disp - lo) / max(hi - lo, 1e-9), 0, 1)
        out = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
        out[~mask] = 0
    return out


def render_sheet(samples: list[dict], width: int = 480) -> np.ndarray:
    """Rows of ``RGB | depth colour map | mask`` (first frame of each sample), BGR uint8."""
    rows = []
    for sample in samples:
        b = decode_window(sample, [0])
        rgb = b["rgb"][0, 0].permute(1, 2, 0).numpy()
        depth, mask = b["depth"][0, 0].float().numpy(), b["mask"][0, 0].numpy()
        h, w = depth.shape
        tiles = [cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), _colorize(depth, mask),
                 cv2.cvtColor(mask.astype(np.uint8) * 255, cv2.COLOR_GRAY2BGR)]
        th = round(h * width / w)
        tiles = [cv2.resize(t, (width, th), interpolation=cv2.INTER_AREA) for t in tiles]
        row = np.concatenate(tiles, axis=1)
        label = f"{b['key'][0]}  {h}x{w}  valid {mask.mean() * 100:.0f}%"
        (tw, tht), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        cv2.rectangle(row, (0, 0), (tw + 10, tht + 10), (0, 0, 0), -1)
        cv2.putText(row, label, (5, tht + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    if not rows:
        raise ValueError("no readable sample to draw")
    header = np.full((24, rows[0].shape[1], 3), 40, np.uint8)
    for i, title in enumerate(("RGB", "depth (disparity colour map, invalid black)", "valid mask")):
        cv2.putText(header, title, (6 + i * width, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([header] + rows, axis=0)


def contact_sheet(samples: list[dict], path: str | Path) -> Path:
    """Write :func:`render_sheet` as a PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), render_sheet(samples)):
        raise OSError(f"could not write {path}")
    return path
