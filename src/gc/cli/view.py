"""``gcrafter-view``: look at a point-map video (and its cameras) in the browser.

    gcrafter-view RESULT.npz [--video VIDEO] [--poses POSES_DIR] [--port 8080] [--host 127.0.0.1]
                  [--max-points N | --stride S] [--max-fused-points N]

RESULT.npz is what ``gcrafter-infer`` writes (``point_map`` [T, H, W, 3], ``mask`` [T, H, W]); VIDEO colours
the points (without it: colours by depth, or the ``images/`` of POSES_DIR); POSES_DIR is the ``--out`` folder
of ``gcrafter-poses`` (cameras, fused cloud). The server listens on 127.0.0.1 unless ``--host`` says
otherwise. See docs/viewing.md.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading

from tqdm.auto import tqdm

__all__ = ["build_parser", "main"]

log = logging.getLogger("gcrafter.view")

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


class _Exit(Exception):
    """A bad argument or input: one line on stderr, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcrafter-view", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("result", help="inference npz: point_map [T,H,W,3] and mask [T,H,W]")
    p.add_argument("--video", help="the clip (video file or frame folder) whose colours the points take")
    p.add_argument("--poses", help="output folder of gcrafter-poses: camera frusta and the fused world cloud")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: every network interface)")
    p.add_argument("--port", type=int, default=8080, help="port (0: any free one; a busy one: the next free)")
    p.add_argument("--max-points", type=int, default=6_000_000,
                   help="points kept in memory over all frames; sets the subsampling stride")
    p.add_argument("--stride", type=int, default=None, help="keep every S-th pixel (overrides --max-points)")
    p.add_argument("--max-fused-points", type=int, default=2_000_000,
                   help="points kept of the fused static cloud and of the dynamic points (each)")
    p.add_argument("--fps", type=float, default=None, help="playback rate (default: the video's, else 24)")
    p.add_argument("--quiet", action="store_true", help="no progress bar in the terminal")
    return p


def _check_args(args) -> None:
    if not 0 <= args.port <= 65535:
        raise _Exit(f"--port {args.port}: expected 0..65535")
    if not args.host.strip():
        raise _Exit("--host: empty address")
    if args.stride is not None and args.stride < 1:
        raise _Exit(f"--stride {args.stride}: expected >= 1")
    if args.max_points < 1:
        raise _Exit(f"--max-points {args.max_points}: expected >= 1")
    if args.max_fused_points < 0:
        raise _Exit(f"--max-fused-points {args.max_fused_points}: expected >= 0")
    if args.fps is not None and not (math.isfinite(args.fps) and 0 < args.fps <= 240):
        raise _Exit(f"--fps {args.fps}: expected a rate in (0, 240]")


def _checked_inputs(args):
    from gcrafter.viewer.load import check_inputs
    from gcrafter.viewer.scene import grid_stride

    try:
        inputs = check_inputs(args.result, args.video, args.poses)
        T, H, W = inputs.num_frames, inputs.height, inputs.width
        stride = args.stride or grid_stride(T, H, W, args.max_points)
    except (FileNotFoundError, ValueError) as e:
        raise _Exit(str(e).splitlines()[0] if str(e) else type(e).__name__) from e
    return inputs, stride


def _address_line(host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    if host in LOCAL_HOSTS:
        return (f"gcrafter-view: http://{shown}:{port}  (listening on {host}: local connections only; "
                f"--host 0.0.0.0 serves every network interface)")
    return f"gcrafter-view: http://{shown}:{port}  (listening on {host}: reachable from the network)"


def serve(args, inputs, stride: int, stop: threading.Event) -> None:
    """Start the server, load with a progress bar (browser and terminal), then play until ``stop``."""
    import viser

    from gcrafter.viewer.app import LoadingPanel, Viewer
    from gcrafter.viewer.load import load_frame_clouds, load_pose_scene

    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    try:
        print(_address_line(args.host, server.get_port()), flush=True)
        T, H, W = inputs.num_frames, inputs.height, inputs.width
        panel = LoadingPanel(server, f"{T} frames of {inputs.result.name}")
        bar = tqdm(total=T, desc="loading", unit="frame", disable=args.quiet)

        def progress(done: int, total: int) -> None:
            panel.update(done, total)
            bar.update(done - bar.n)

        clouds = load_frame_clouds(inputs, stride, progress)
        bar.close()
        poses = None
        if inputs.poses is not None:
            poses = load_pose_scene(inputs.poses, T, H, W, args.max_fused_points, args.max_fused_points)
        panel.close()
        log.info("holding %d frames of %dx%d points (every %d px): %.1f MB", T, clouds.points.shape[2],
                 clouds.points.shape[1], stride, clouds.nbytes / 2**20)
        fps = args.fps or (inputs.video.fps if inputs.video is not None else 24.0)
        viewer = Viewer(server, clouds, poses, inputs.K, fps, title=inputs.result.name)
        print(f"gcrafter-view: ready ({T} frames, every {stride} px kept); Ctrl+C stops", flush=True)
        viewer.play(stop)
    finally:
        server.stop()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        _check_args(args)
        inputs, stride = _checked_inputs(args)
    except _Exit as e:
        if os.environ.get("GCRAFTER_DEBUG"):
            raise
        print(f"gcrafter-view: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        serve(args, inputs, stride, stop)
    except KeyboardInterrupt:
        pass
    except (OSError, ValueError, KeyError) as e:  # an input that went bad while loading (truncated, changed)
        if os.environ.get("GCRAFTER_DEBUG"):
            raise
        print(f"gcrafter-view: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
