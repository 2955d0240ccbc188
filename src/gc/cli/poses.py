"""``gcrafter-poses``: camera poses and a fused 3D/4D point cloud from an inference result.

    gcrafter-poses PRED.npz VIDEO --out DIR [--window 12 --overlap 6] [--tracks T.npz]
                   [--dynamic-masks MASKS] [--voxel-size V] [...]

PRED.npz is what ``gcrafter-infer`` (or the released run.py) writes: ``point_map`` [T, H, W, 3] and
``mask`` [T, H, W], optionally intrinsics. VIDEO is the clip (mp4 or a folder of frames). See
docs/poses.md for the outputs.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gcrafter.cli.checks import add_input_flags, check_poses_args, report
from gcrafter.export.prediction import frame_selection, frame_selection_text
from gcrafter.poses.fusion import fuse_point_maps
from gcrafter.poses.io import (
    load_frames,
    load_masks,
    load_prediction,
    load_tracks,
    resize_frames,
    resize_masks,
)
from gcrafter.poses.optimize import PoseConfig
from gcrafter.poses.reconstruct import ReconstructConfig, estimate_cameras
from gcrafter.poses.tracks import LKConfig, Tracks
from gcrafter.poses.writers import write_reconstruction

log = logging.getLogger("gcrafter.poses")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcrafter-poses", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("prediction", help="inference npz with point_map [T,H,W,3] and mask [T,H,W]")
    p.add_argument("video", nargs="?", help="the clip: a video file or a folder of frames (needed unless --tracks)")
    p.add_argument("--out", required=True, help="output folder")
    g = p.add_argument_group("correspondences")
    g.add_argument("--window", type=int, default=ReconstructConfig.window, help="frames per tracking window")
    g.add_argument("--overlap", type=int, default=ReconstructConfig.overlap, help="frames shared by consecutive windows")
    g.add_argument("--tracks", help="external 2D tracks npz: tracks [N,T,2] pixels (+ visibility [N,T]); "
                                    "CoTracker [1,T,N,2] also read")
    g.add_argument("--tracks-layout", default="auto", choices=["auto", "NT", "TN"], help="axis order of --tracks")
    g.add_argument("--dynamic-masks", help="moving-object masks (True/white = dynamic): a mask video, a folder "
                                           "of PNGs, or an npy/npz [T,H,W]")
    g.add_argument("--dynamic-dilate", type=int, default=ReconstructConfig.dynamic_dilate, help="grow dynamic masks by this many pixels")
    g.add_argument("--max-corners", type=int, default=LKConfig.max_corners, help="LK features per window")
    g.add_argument("--lk-window", type=int, default=LKConfig.win_size, help="LK window size (pixels)")
    g.add_argument("--fb-threshold", type=float, default=LKConfig.fb_threshold, help="LK forward-backward tolerance (pixels)")
    g.add_argument("--max-tracks-per-window", type=int, default=None, help="random subset per window")
    g.add_argument("--track-edge-threshold", type=float, default=ReconstructConfig.seed_edge_threshold,
                   help="LK tracks keep half a window away from relative depth jumps above this (0 = off)")
    g = p.add_argument_group("cameras")
    g.add_argument("--intrinsics", default="auto", choices=["auto", "given", "shared", "per-frame"],
                   help="auto: from the npz (intrinsics/K/focal) or --K, else one least-squares fit for the clip")
    g.add_argument("--K", help="fx,fy,cx,cy in pixels of the point map (implies --intrinsics given)")
    g.add_argument("--square-pixels", action="store_true", help="fit fx = fy")
    g.add_argument("--optimize-focal", action="store_true", help="optimise one shared focal scale")
    g.add_argument("--optimize-depth-scale", action="store_true", help="optimise a depth scale per frame (flicker)")
    g.add_argument("--loss", default=PoseConfig.loss, choices=["huber", "cauchy", "l2"], help="robust loss")
    g.add_argument("--delta", type=float, default=PoseConfig.delta, help="robust loss scale (pixels)")
    g.add_argument("--depth-weight", type=float, default=PoseConfig.depth_weight, help="weight of the relative-depth residual")
    g.add_argument("--iters", type=int, default=PoseConfig.lm_iters, help="Levenberg-Marquardt iterations at most")
    g = p.add_argument_group("point cloud")
    g.add_argument("--voxel-size", type=float, default=0.0, help="voxel edge (point-map units); 0 = ~2 px at the median depth")
    g.add_argument("--fuse-stride", type=int, default=1, help="use every n-th frame for the static cloud")
    g.add_argument("--edge-threshold", type=float, default=0.05, help="drop pixels at relative depth jumps above this")
    g.add_argument("--ascii-ply", action="store_true", help="write ASCII instead of binary PLY")
    g.add_argument("--no-dynamic-ply", action="store_true", help="skip the per-frame dynamic PLYs (npz only)")
    g.add_argument("--colmap-points", action="store_true", help="also put the static cloud into points3D.txt")
    g.add_argument("--no-images", action="store_true", help="do not write images/ for COLMAP")
    g.add_argument("--glb", action="store_true", help="also scene.glb: the fused cloud and the camera frusta (glTF)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    add_input_flags(p)
    return p


def _parse_K(text: str) -> np.ndarray:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4 or min(vals[:2]) <= 0:
        raise ValueError(f"--K expects fx,fy,cx,cy (4 numbers, positive focal), got {text!r}")
    return np.array(vals)


def _match_resolution(name: str, arr_hw: tuple[int, int], target_hw: tuple[int, int], path: str) -> None:
    (h, w), (H, W) = arr_hw, target_hw
    if (h, w) != (H, W) and abs(w / h - W / H) > 0.01 * (W / H):
        raise ValueError(f"{path}: {name} are {w}x{h} but the point map is {W}x{H} (aspect ratios differ)")


def run(args: argparse.Namespace) -> dict:
    t0 = time.perf_counter()
    progress = not args.quiet
    pred = load_prediction(args.prediction)
    T, H, W = pred.mask.shape
    log.info("prediction %s: %d frames, %dx%d", pred.path, T, W, H)
    if args.video is None and args.tracks is None:
        raise ValueError("VIDEO is required unless --tracks is given (the built-in tracker needs the frames)")
    frames = None
    selection = frame_selection(pred.path)  # the video's frames the prediction holds (gcrafter-infer's stride)
    kept = frame_selection_text(selection)
    if args.video is not None:
        frames = load_frames(args.video, args.allow_short_video, args.allow_corrupt_frames, selection)
        if len(frames) != T:
            raise ValueError(f"{args.video}: video has {len(frames)} frames{kept} but the prediction has {T}")
        _match_resolution("frames", frames.shape[1:3], (H, W), args.video)
        src_hw = frames.shape[1:3]
        if src_hw != (H, W):
            log.info("resizing frames from %dx%d to the point-map resolution %dx%d", src_hw[1], src_hw[0], W, H)
            frames = resize_frames(frames, H, W)
    else:
        src_hw = (H, W)
    dynamic = None
    if args.dynamic_masks:
        dynamic = load_masks(args.dynamic_masks, args.allow_short_video, args.allow_corrupt_frames, selection)
        if len(dynamic) != T:
            raise ValueError(f"{args.dynamic_masks}: {len(dynamic)} dynamic masks{kept} but the prediction has {T} frames")
        _match_resolution("dynamic masks", dynamic.shape[1:3], (H, W), args.dynamic_masks)
        dynamic = resize_masks(dynamic, H, W)
    tracks = None
    if args.tracks:
        tracks = load_tracks(args.tracks, T, args.tracks_layout)
        if src_hw != (H, W):  # tracks are in pixels of the video frames
            sx, sy = W / src_hw[1], H / src_hw[0]
            xy = (tracks.xy + 0.5) * np.array([sx, sy], np.float32) - 0.5
            tracks = Tracks(xy, tracks.visible, tracks.window)
    K = _parse_K(args.K) if args.K else pred.K
    intr = "given" if args.K else args.intrinsics
    pose_cfg = PoseConfig(
        loss=args.loss, delta=args.delta, depth_weight=args.depth_weight, optimize_focal=args.optimize_focal,
        optimize_depth_scale=args.optimize_depth_scale, lm_iters=args.iters,
    )
    cfg = ReconstructConfig(
        window=args.window, overlap=args.overlap, intrinsics=intr, square_pixels=args.square_pixels,
        dynamic_dilate=args.dynamic_dilate, max_tracks_per_window=args.max_tracks_per_window,
        seed_edge_threshold=args.track_edge_threshold,
        tracker=LKConfig(max_corners=args.max_corners, win_size=args.lk_window, fb_threshold=args.fb_threshold),
        pose=pose_cfg,
    )
    est = estimate_cameras(pred.point_map, pred.mask, frames, dynamic, tracks, K, cfg, progress=progress)
    res = est.result
    c2w = res.c2w.numpy()
    Kout = res.K.numpy()
    colors = frames if frames is not None else np.full((T, H, W, 3), 180, np.uint8)
    cloud = fuse_point_maps(
        pred.point_map[..., 2], pred.mask, c2w, Kout, colors, dynamic=dynamic, depth_scale=res.depth_scale.numpy(),
        voxel=args.voxel_size, stride=args.fuse_stride, edge_threshold=args.edge_threshold, progress=progress,
    )
    shared = est.K_source != "per-frame fit" and np.allclose(Kout, Kout[:1])
    out = Path(args.out)
    paths = write_reconstruction(
        out, c2w, Kout, frames, cloud, shared_camera=shared, binary_ply=not args.ascii_ply,
        write_images=not args.no_images, dynamic_ply=not args.no_dynamic_ply, colmap_points=args.colmap_points,
        extra_poses={"depth_scale": res.depth_scale.numpy()}, image_size=(H, W), glb=args.glb,
    )
    np.savez(out / "tracks.npz", tracks=est.tracks.xy, visibility=est.tracks.visible, window=est.tracks.window,
             windows=np.array(est.windows))
    paths["tracks"] = str(out / "tracks.npz")
    report = {
        "prediction": str(pred.path),
        "video": args.video,
        "frames": T,
        "height": H,
        "width": W,
        "static_points": int(len(cloud.points)),
        "dynamic_points": int(len(cloud.dynamic_points)),
        "voxel_size": cloud.voxel,
        "seconds_total": time.perf_counter() - t0,
        "outputs": paths,
        **{k: v for k, v in est.stats.items() if k != "config"},
        "config": est.stats.get("config"),
    }
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        check_poses_args(args)
        if args.threads:
            torch.set_num_threads(args.threads)
        rep = run(args)
    except (FileNotFoundError, ValueError) as e:
        return report("gcrafter-poses", e)
    print(f"gcrafter-poses: {rep['frames']} cameras, median reprojection {rep['reproj_median_px']:.3f} px, "
          f"{rep['static_points']} static points -> {args.out} ({rep['seconds_total']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
