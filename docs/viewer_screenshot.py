"""Make ``docs/viewer.png``: gcrafter-view on a procedural clip, in headless Chromium.

The clip is a procedural RGB-D video (``data_prep.synthetic``: a textured room, a moving camera), written as
a ``gcrafter-infer`` result with its exact geometry as the point map and as an mp4; ``gcrafter-poses`` then
estimates its cameras. Run from the repository root (needs ``chromium``):

    python docs/viewer_screenshot.py [--out docs/viewer.png] [--frames 48] [--keep DIR]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_prep.synthetic import render_sequence  # noqa: E402
from gcrafter.export import StreamingNpzWriter  # noqa: E402
from tests.headless_chromium import Chromium, stop_process_group  # noqa: E402


def write_clip(folder: Path, frames: int, height: int, width: int) -> tuple[Path, Path]:
    """``clip.npz`` (camera-frame points of the rendered depth, mask, intrinsics) and ``clip.mp4``."""
    raw, _ = render_sequence(seed=3, index=1, frames=frames, height=height, width=width)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    npz, mp4 = folder / "clip.npz", folder / "clip.mp4"
    video = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (width, height))
    with StreamingNpzWriter(npz, frames, height, width) as w:
        for t, f in enumerate(raw):
            fx, fy, cx, cy = f.K
            z = np.where(f.mask, f.depth, 0.0)
            w.write(t, np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], -1)[None], f.mask[None])
            video.write(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
        w.add_array("intrinsics", np.stack([f.K for f in raw]).astype(np.float32))
    video.release()
    return npz, mp4


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/viewer.png")
    p.add_argument("--frames", type=int, default=48)
    p.add_argument("--keep", help="folder for the clip, result and poses (default: a temporary one)")
    a = p.parse_args()
    folder = Path(a.keep or tempfile.mkdtemp(prefix="gcrafter-view-shot-"))
    folder.mkdir(parents=True, exist_ok=True)
    npz, mp4 = write_clip(folder, a.frames, 320, 640)
    subprocess.run([sys.executable, "-m", "gcrafter.cli.poses", str(npz), str(mp4), "--out", str(folder / "poses"),
                    "--quiet", "--no-images"], check=True)
    log = folder / "view.log"
    with open(log, "w") as f:
        server = subprocess.Popen([sys.executable, "-m", "gcrafter.cli.view", str(npz), "--video", str(mp4),
                                   "--poses", str(folder / "poses"), "--port", "0", "--quiet"],
                                  stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while "gcrafter-view: ready" not in log.read_text():
            if server.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"gcrafter-view did not start:\n{log.read_text()}")
            time.sleep(0.5)
        url = re.search(r"gcrafter-view: (http://\S+)", log.read_text()).group(1)
        with Chromium(width=1400, height=820) as b:
            b.open(url)
            time.sleep(20)
            b.call("Runtime.evaluate", expression=(
                "document.querySelectorAll('.mantine-Notification-root').forEach(e => e.remove())"))
            time.sleep(2)
            cv2.imwrite(a.out, cv2.cvtColor(b.screenshot(), cv2.COLOR_RGB2BGR))
    finally:
        stop_process_group(server)
    print(f"wrote {a.out} (inputs in {folder})")


if __name__ == "__main__":
    main()
