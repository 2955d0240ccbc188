"""Peak memory of gcrafter-view's loading against the size of the result it reads.

    python benchmarks/viewer_memory.py [--frames 110] [--height 576] [--width 1024] [--max-points 6000000]
                                       [--no-video]

Writes a result of ``frames x height x width`` (float16 points, mask, intrinsics; as gcrafter-infer) and an
mp4 of the same size into a temporary folder, then loads them as the viewer does
(:func:`gcrafter.viewer.load_frame_clouds`) in a fresh process and reports the peak resident memory of
the load above the resident memory before it (Linux: the high-water mark ``VmHWM`` is reset through
``/proc/self/clear_refs`` once the modules are imported), next to the arrays kept and to the point map
read whole (as float32, what a viewer holding everything would pay). Prints a table; the last line is one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def _status_mb(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0  # kB
    raise RuntimeError(f"/proc/self/status has no {key}")


def _load(q, npz: str, video: str | None, max_points: int) -> None:
    from gcrafter.viewer.load import check_inputs, load_frame_clouds
    from gcrafter.viewer.scene import grid_stride

    Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS
    before = _status_mb("VmRSS")
    t0 = time.perf_counter()
    inputs = check_inputs(npz, video)
    stride = grid_stride(inputs.num_frames, inputs.height, inputs.width, max_points)
    clouds = load_frame_clouds(inputs, stride)
    q.put({"peak_mb": _status_mb("VmHWM") - before, "seconds": time.perf_counter() - t0, "stride": stride,
           "points": int(np.prod(clouds.points.shape[:3])), "kept_mb": clouds.nbytes / 2**20})


def _in_child(target, *args) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=target, args=(q, *args))
    p.start()
    out = q.get()
    p.join()
    return out


def write_inputs(folder: Path, T: int, H: int, W: int, video: bool) -> tuple[Path, Path | None]:
    from gcrafter.export import StreamingNpzWriter

    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    npz = folder / "clip.npz"
    mp4 = folder / "clip.mp4" if video else None
    writer = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, (W, H)) if video else None
    with StreamingNpzWriter(npz, T, H, W) as w:
        for t in range(T):
            z = 2.0 + np.sin(u / 50.0 + t / 10.0) + rng.random((H, W), np.float32) * 0.01  # [H, W]
            w.write(t, np.stack([(u - W / 2) / W * z, (v - H / 2) / W * z, z], -1)[None], (z > 1.2)[None])
            if writer is not None:
                writer.write(((np.stack([u / W, v / H, z / 4], -1)) * 255).astype(np.uint8))
        w.add_array("intrinsics", np.tile(np.array([W, W, W / 2, H / 2], np.float32), (T, 1)))
    if writer is not None:
        writer.release()
    return npz, mp4


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=110)
    p.add_argument("--height", type=int, default=576)
    p.add_argument("--width", type=int, default=1024)
    p.add_argument("--max-points", type=int, default=6_000_000)
    p.add_argument("--no-video", action="store_true")
    a = p.parse_args()
    T, H, W = a.frames, a.height, a.width
    with tempfile.TemporaryDirectory(prefix="gcrafter-view-mem-") as tmp:
        npz, mp4 = write_inputs(Path(tmp), T, H, W, not a.no_video)
        run = _in_child(_load, str(npz), None if mp4 is None else str(mp4), a.max_points)
    whole_mb = T * H * W * 3 * 4 / 2**20
    extra = run["peak_mb"]
    rows = [
        ("result", f"{T} x {H} x {W}"),
        ("video", "none" if mp4 is None else "mp4, same size"),
        (f"stride (--max-points {a.max_points})", str(run["stride"])),
        ("points kept", f"{run['points']:,}"),
        ("arrays kept (MB)", f"{run['kept_mb']:.1f}"),
        ("peak RSS of the load (MB)", f"{extra:.1f}"),
        ("point map read whole, float32 (MB)", f"{whole_mb:.1f}"),
        ("load time (s)", f"{run['seconds']:.1f}"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    print(json.dumps({"frames": T, "height": H, "width": W, "video": mp4 is not None, "stride": run["stride"],
                      "points_kept": run["points"], "kept_mb": round(run["kept_mb"], 1),
                      "load_peak_mb": round(extra, 1), "whole_point_map_mb": round(whole_mb, 1),
                      "load_seconds": round(run["seconds"], 1)}))


if __name__ == "__main__":
    main()
