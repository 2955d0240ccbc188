"""How exact are the training targets? Analytic scenes through the shard codec and the augmentation.

Each analytic scene (:mod:`data_prep.analytic_scenes`: two slanted planes, a sphere in front of a wall
under an invalid sky, a step between two planes) is rendered as a raw frame, stored at 320x640 by the
builder's own resize (:func:`data_prep.build.cover_resize_frame`) and the shard writer (JPEG + 16-bit
log-depth PNG), read back from the tar and decoded by the training decoder (:func:`gcrafter.data.decode.
decode_window`) at zoom 1.0 / 1.25 / 1.5 (the random-resize augmentation, centre crop). The exact target
is the scene rendered with the decoded batch's intrinsics. Rows ``build x1.25`` start from a 512x512 raw
frame (3DKenBurns' size), so the builder upsamples.

Per row: mean and p99 target-normal error (degrees, against the analytic normals, pixels more than
``EDGE_RADIUS`` from an edge, the sky or the border), mean relative depth error there (after the one
clip scale), and flying pixels (target depths strictly between the two sides of a discontinuity). The JSON
line's ``normal_err_deg_zoom_1_0`` is the codec's own floor.

    python benchmarks/target_fidelity.py [--height 320 --width 640]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import webdataset as wds

from data_prep.analytic_scenes import SCENES, edge_band, flying_pixels, normal_error_deg, render, scene_camera
from data_prep.build import cover_resize_frame
from data_prep.readers.base import RawFrame
from data_prep.shards.writer import AtomicShardWriter, ClipRecord, encode_clip
from gcrafter.data.decode import decode_window

ZOOMS = (1.0, 1.25, 1.5)
EDGE_RADIUS = 3  # output pixels: normals this close to an edge, the sky or the border are not scored
RAW_UPSAMPLE = (512, 512)  # a 3DKenBurns frame


def texture(height: int, width: int) -> np.ndarray:
    """A smooth uint8 RGB pattern ``[h, w, 3]`` (the RGB is not scored)."""
    v, u = np.meshgrid(np.linspace(0, 6, height), np.linspace(0, 12, width), indexing="ij")
    rgb = np.stack([np.sin(u) + np.cos(v), np.sin(u + v), np.cos(u - 2 * v)], -1)  # [h, w, 3]
    return ((rgb - rgb.min()) / np.ptp(rgb) * 255).astype(np.uint8)


def raw_frame(scene: str, height: int, width: int) -> RawFrame:
    K = scene_camera(height, width)
    depth, label, _ = render(scene, K, height, width)
    return RawFrame(rgb=texture(height, width), depth=depth.astype(np.float32), mask=label > 0, K=K, frame_id=0)


def write_shard(path: Path, raws: dict[str, RawFrame], height: int, width: int) -> None:
    """One sample per scene, resized by the builder, written by the shard writer."""
    with AtomicShardWriter(path) as writer:
        for name, raw in raws.items():
            frame = cover_resize_frame(raw, height, width)
            writer.write(encode_clip(ClipRecord("analytic", name, 0, [0], [frame], True, False)), 1)


def read_shard(path: Path) -> dict[str, dict]:
    """``{sequence: raw sample}`` (member bytes) of a shard."""
    pipe = wds.DataPipeline(wds.SimpleShardList([str(path)]), wds.tarfile_to_samples())
    return {s["__key__"].rsplit("/", 1)[0]: s for s in pipe}


def score(sample: dict, scene: str, height: int, width: int, zoom: float) -> dict:
    batch = decode_window(sample, [0], (height, width), zoom)
    depth = batch["depth"][0, 0].double().numpy()  # [h, w], mean valid z = 1
    K = batch["K"][0, 0].double().numpy()
    true, label, normals = render(scene, K, height, width)
    away = ~edge_band(label, EDGE_RADIUS) & (label > 0)
    err = normal_error_deg(depth, K, normals, away)
    ok = away & (depth > 0)
    scale = np.median(true[ok] / depth[ok])  # the clip scale the decoder divided by
    rel = np.abs(depth[ok] * scale - true[ok]) / true[ok]
    leaked = int(((depth > 0) & (label == 0) & ~edge_band(label, 1)).sum())  # valid target deep inside the sky
    return {"normal_mean": float(err.mean()), "normal_p99": float(np.percentile(err, 99)),
            "depth_rel": float(rel.mean()), "flying": int(flying_pixels(depth * scale, scene, K).sum()),
            "leaked": leaked}


def run(height: int, width: int) -> dict:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        stored = Path(tmp) / "stored.tar"
        upsampled = Path(tmp) / "upsampled.tar"
        write_shard(stored, {s: raw_frame(s, height, width) for s in SCENES}, height, width)
        write_shard(upsampled, {s: raw_frame(s, *RAW_UPSAMPLE) for s in SCENES}, height, width)
        for label, path, zooms in (("stored", stored, ZOOMS), ("build x1.25", upsampled, (1.0,))):
            samples = read_shard(path)
            for scene in SCENES:
                for zoom in zooms:
                    rows.append({"source": label, "scene": scene, "zoom": zoom,
                                 **score(samples[scene], scene, height, width, zoom)})
    print(f"{'source':<12} {'scene':<9} {'zoom':>5} {'normal mean':>12} {'normal p99':>11} {'depth rel':>10} "
          f"{'flying':>7} {'leaked':>7}")
    for r in rows:
        print(f"{r['source']:<12} {r['scene']:<9} {r['zoom']:>5.2f} {r['normal_mean']:>12.3f} {r['normal_p99']:>11.3f} "
              f"{r['depth_rel']:>10.2e} {r['flying']:>7d} {r['leaked']:>7d}")

    def mean(key: str, zoom: float, source: str = "stored") -> float:
        vals = [r[key] for r in rows if r["source"] == source and r["zoom"] == zoom]
        return float(f"{np.mean(vals):.4g}")

    return {
        "normal_err_deg_zoom_1_0": mean("normal_mean", 1.0),
        "normal_err_deg_zoom_1_25": mean("normal_mean", 1.25),
        "normal_err_deg_zoom_1_5": mean("normal_mean", 1.5),
        "normal_p99_deg_zoom_1_5": mean("normal_p99", 1.5),
        "depth_rel_err_zoom_1_0": mean("depth_rel", 1.0),
        "depth_rel_err_zoom_1_5": mean("depth_rel", 1.5),
        "normal_err_deg_build_upsample": mean("normal_mean", 1.0, "build x1.25"),
        "flying_pixels": int(sum(r["flying"] for r in rows)),
        "leaked_invalid_pixels": int(sum(r["leaked"] for r in rows)),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--height", type=int, default=320)
    ap.add_argument("--width", type=int, default=640)
    args = ap.parse_args(argv)
    result = run(args.height, args.width)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
