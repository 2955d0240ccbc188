"""Accuracy of camera poses recovered from point maps on procedural clips with known trajectories.

Sources: the textured box room of ``gcrafter.poses.synthetic`` (four trajectories, optional moving ball)
and, when importable, the ``data_prep.synthetic`` training scenes (open rooms, zooming camera). Each clip
is solved from its ground-truth point maps with exact 2D tracks and with the built-in LK tracker, and
again with degraded point maps (multiplicative depth noise, per-frame scale flicker). Errors: ATE after
a Umeyama sim3 alignment (RMSE of camera centres, and relative to the path length), RRE (mean
consecutive-frame relative rotation error, degrees) and ARE max (worst rotation relative to frame 0,
which includes drift). Also times a 110-frame clip end to end (tracking + optimisation) on the CPU.

    python benchmarks/poses.py [--frames 48] [--height 144 --width 192] [--quick]

Prints a table; the last line is one JSON object of headline figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import numpy as np
import torch

from gcrafter.poses.metrics import trajectory_errors
from gcrafter.poses.optimize import PoseConfig
from gcrafter.poses.reconstruct import ReconstructConfig, estimate_cameras
from gcrafter.poses.synthetic import (
    TRAJECTORIES,
    gt_tracks,
    perturb_point_map,
    render_clip,
    tracks_from_geometry,
)
from gcrafter.poses.tracks import make_windows


def _room_clips(frames: int, H: int, W: int, names) -> list[dict]:
    out = []
    for name in names:
        c = render_clip(name, frames, height=H, width=W, moving_object=True, seed=7)
        out.append({"source": "room", "name": name, "frames": c.frames, "point_map": c.point_map, "mask": c.mask,
                    "dynamic": c.dynamic, "K": c.K, "c2w": c.c2w, "clip": c})
    return out


def _data_prep_clips(frames: int, H: int, W: int, count: int) -> list[dict]:
    try:
        from data_prep.synthetic import render_sequence
    except ImportError:
        return []
    out = []
    for idx in range(count):
        raw, c2w = render_sequence(seed=11, index=idx, frames=frames, height=H, width=W, split="val")
        depth = np.stack([r.depth for r in raw]).astype(np.float32)
        mask = np.stack([r.mask for r in raw])
        K = np.stack([r.K for r in raw])
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        pm = np.stack([(u - K[:, 2, None, None]) / K[:, 0, None, None] * depth,
                       (v - K[:, 3, None, None]) / K[:, 1, None, None] * depth, depth], -1).astype(np.float32)
        out.append({"source": "data_prep", "name": f"seq{idx}", "frames": np.stack([r.rgb for r in raw]), "point_map": pm,
                    "mask": mask, "dynamic": None, "K": K, "c2w": c2w, "clip": None})
    return out


def _exact_tracks(clip: dict, windows, per_window: int, include_dynamic: bool = False):
    if clip["clip"] is not None:
        return gt_tracks(clip["clip"], windows, per_window, include_dynamic=include_dynamic, seed=5)
    return tracks_from_geometry(clip["point_map"][..., 2], clip["mask"], clip["K"], clip["c2w"], windows, per_window, seed=5)


def _run(clip: dict, condition: str, args) -> dict:
    T = clip["point_map"].shape[0]
    windows = make_windows(T, 12, 6)
    pm, dyn, tracks, pose = clip["point_map"], None, None, PoseConfig(loss=args.loss)
    intr = "per-frame" if clip["source"] == "data_prep" else "shared"  # zooming camera vs fixed lens
    use_lk = condition.startswith("lk")
    if condition in ("gt", "lk"):
        pass
    elif condition in ("noise3", "lk+noise3"):
        pm = perturb_point_map(pm, 0.03, 0.0, smooth=9, seed=1)
    elif condition == "noise5":
        pm = perturb_point_map(pm, 0.05, 0.0, smooth=9, seed=1)
    elif condition in ("flicker3", "flicker3+scale"):
        pm = perturb_point_map(pm, 0.0, 0.03, seed=2)
        pose = PoseConfig(loss=args.loss, optimize_depth_scale=condition.endswith("scale"))
    elif condition in ("dyn-unmasked", "dyn-masked"):
        dyn = clip["dynamic"] if condition == "dyn-masked" else None
    else:
        raise ValueError(condition)
    if not use_lk:
        tracks = _exact_tracks(clip, windows, args.tracks, include_dynamic=condition.startswith("dyn"))
    elif clip["dynamic"] is not None:
        dyn = clip["dynamic"]
    cfg = ReconstructConfig(intrinsics=intr, pose=pose)
    t0 = time.perf_counter()
    est = estimate_cameras(pm, clip["mask"], clip["frames"] if use_lk else None, dyn, tracks, None, cfg, progress=False)
    sec = time.perf_counter() - t0
    err = trajectory_errors(est.result.c2w.numpy(), clip["c2w"])
    return {"source": clip["source"], "clip": clip["name"], "condition": condition, "seconds": sec,
            "reproj_px": est.stats["reproj_median_px"], **err}


def _timing_110(H: int, W: int) -> dict:
    c = render_clip("shake", 110, height=H, width=W, moving_object=True, seed=3)
    t0 = time.perf_counter()
    est = estimate_cameras(c.point_map, c.mask, c.frames, c.dynamic, cfg=ReconstructConfig(), progress=False)
    sec = time.perf_counter() - t0
    err = trajectory_errors(est.result.c2w.numpy(), c.c2w)
    return {"seconds": sec, "optimise_seconds": est.stats["seconds"], "pairs": est.stats["pairs"],
            "iterations": est.stats["iterations"], **err}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--height", type=int, default=144)
    ap.add_argument("--width", type=int, default=192)
    ap.add_argument("--tracks", type=int, default=150, help="exact tracks seeded per window")
    ap.add_argument("--data-prep-clips", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--loss", default=PoseConfig.loss, choices=["huber", "cauchy", "l2"], help="robust loss")
    ap.add_argument("--quick", action="store_true", help="two room trajectories, 24 frames, no 110-frame timing")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.WARNING)
    names = TRAJECTORIES
    if args.quick:
        args.frames, names, args.data_prep_clips = 24, ("orbit", "shake"), 1
    clips = _room_clips(args.frames, args.height, args.width, names) + _data_prep_clips(args.frames, args.height, args.width, args.data_prep_clips)
    rows = []
    for clip in clips:
        conds = ["gt", "lk", "noise3", "lk+noise3", "noise5", "flicker3", "flicker3+scale"]
        if clip["dynamic"] is not None:
            conds += ["dyn-unmasked", "dyn-masked"]
        for cond in conds:
            rows.append(_run(clip, cond, args))
    hdr = f"{'source':<10}{'clip':<9}{'condition':<16}{'ATE':>9}{'ATE/path':>10}{'RRE deg':>9}{'ARE max':>9}{'reproj px':>10}{'sec':>7}"
    print(f"camera poses from point maps ({args.frames} frames, {args.height}x{args.width}, windows 12/6, CPU)")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['source']:<10}{r['clip']:<9}{r['condition']:<16}{r['ate']:>9.4f}{r['ate_rel']:>10.4f}{r['rre_deg']:>9.3f}"
              f"{r['are_max_deg']:>9.3f}{r['reproj_px']:>10.3f}{r['seconds']:>7.1f}")

    def agg(cond: str, key: str, fn=np.mean) -> float:
        vals = [r[key] for r in rows if r["condition"] == cond]
        return float(fn(vals)) if vals else float("nan")

    print()
    print(f"{'condition':<16}{'mean ATE/path':>14}{'mean RRE deg':>13}{'max ARE deg':>12}")
    for cond in dict.fromkeys(r["condition"] for r in rows):
        print(f"{cond:<16}{agg(cond, 'ate_rel'):>14.4f}{agg(cond, 'rre_deg'):>13.3f}{agg(cond, 'are_max_deg', np.max):>12.3f}")
    headline = {
        "rre_deg_gt": round(agg("gt", "rre_deg"), 4),
        "are_max_deg_gt": round(agg("gt", "are_max_deg", np.max), 4),
        "ate_rel_gt": round(agg("gt", "ate_rel"), 5),
        "rre_deg_lk": round(agg("lk", "rre_deg"), 4),
        "are_max_deg_lk": round(agg("lk", "are_max_deg", np.max), 4),
        "ate_rel_lk": round(agg("lk", "ate_rel"), 5),
        "rre_deg_noise5": round(agg("noise5", "rre_deg"), 4),
        "are_max_deg_noise5": round(agg("noise5", "are_max_deg", np.max), 4),
        "are_max_deg_flicker3": round(agg("flicker3", "are_max_deg", np.max), 4),
        "are_max_deg_flicker3_scale": round(agg("flicker3+scale", "are_max_deg", np.max), 4),
        "are_max_deg_dyn_unmasked": round(agg("dyn-unmasked", "are_max_deg", np.max), 4),
        "are_max_deg_dyn_masked": round(agg("dyn-masked", "are_max_deg", np.max), 4),
        "clips": len(clips),
    }
    if not args.quick:
        t = _timing_110(args.height, args.width)
        print()
        print(f"110-frame clip (shake, {args.height}x{args.width}, LK, masked ball): {t['seconds']:.1f} s total, "
              f"{t['optimise_seconds']:.1f} s optimisation ({t['pairs']} pairs, {t['iterations']} LM iterations), "
              f"RRE {t['rre_deg']:.3f} deg, ARE max {t['are_max_deg']:.3f} deg, ATE/path {t['ate_rel']:.4f}")
        headline["seconds_110_frames"] = round(t["seconds"], 1)
        headline["rre_deg_110_frames_lk"] = round(t["rre_deg"], 4)
    print(json.dumps(headline))


if __name__ == "__main__":
    main()
