"""gcrafter-view in a real browser: the server in a subprocess, headless Chromium (software WebGL) draws it.

Needs Debian's ``chromium`` (``apt-get install -y chromium``); skipped without it. Slow: the server imports
torch and the browser renders WebGL on the CPU.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.headless_chromium import Chromium, find_chromium, stop_process_group
from tests.viewer_fixtures import GREEN, RED, write_frames, write_result

pytestmark = pytest.mark.slow

BROWSER = find_chromium()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_line(log: Path, pattern: str, proc: subprocess.Popen, timeout: float) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, log.read_text(errors="replace"))
        if m:
            return m
        if proc.poll() is not None:
            raise AssertionError(f"gcrafter-view exited with {proc.returncode}:\n{log.read_text()}")
        time.sleep(0.2)
    raise AssertionError(f"gcrafter-view printed no {pattern!r} within {timeout:.0f} s:\n{log.read_text()}")


def _pixels_near(rgb: np.ndarray, color: tuple[int, int, int], tol: int = 40) -> int:
    return int((np.abs(rgb.astype(int) - np.array(color)).max(-1) <= tol).sum())


def _scene_area(rgb: np.ndarray) -> np.ndarray:
    """The 3D canvas without the control panel (right) and the axes gizmo (bottom left)."""
    H, W = rgb.shape[:2]
    out = rgb[:, : int(W * 0.72)].copy()
    out[H - 120 :, :120] = 255
    return out


@pytest.mark.skipif(BROWSER is None, reason="no Chromium on PATH (apt-get install -y chromium) for the browser test")
def test_viewer_draws_the_points_in_chromium(tmp_path):
    T, H, W = 3, 48, 64
    npz, frames = write_result(tmp_path, T, H, W), write_frames(tmp_path, T, H, W)
    port = _free_port()
    log = tmp_path / "server.log"
    with open(log, "w") as f:
        server = subprocess.Popen(
            [sys.executable, "-m", "gcrafter.cli.view", str(npz), "--video", str(frames), "--port", str(port), "--quiet"],
            stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    browser = None
    try:
        url = _wait_for_line(log, r"gcrafter-view: (http://127\.0\.0\.1:\d+)", server, 300).group(1)
        _wait_for_line(log, r"gcrafter-view: ready", server, 120)
        browser = Chromium(BROWSER, width=1280, height=800)
        browser.open(url)
        deadline, red, green = time.monotonic() + 180, 0, 0
        while time.monotonic() < deadline:
            time.sleep(2.0)
            shot = browser.screenshot()
            scene = _scene_area(shot)
            red, green = _pixels_near(scene, RED), _pixels_near(scene, GREEN)
            if red > 2000 and green > 2000:
                break
        cv2.imwrite(str(tmp_path / "viewer.png"), cv2.cvtColor(shot, cv2.COLOR_RGB2BGR))
        assert red > 2000 and green > 2000, f"points not drawn: {red} red, {green} green pixels (see {tmp_path / 'viewer.png'})"
        # the points are the video's two halves: red on the left of green, and little else but background
        ys, xs = np.nonzero(np.abs(scene.astype(int) - np.array(RED)).max(-1) <= 40)
        yg, xg = np.nonzero(np.abs(scene.astype(int) - np.array(GREEN)).max(-1) <= 40)
        assert np.median(xs) < np.median(xg) and abs(np.median(ys) - np.median(yg)) < 0.2 * shot.shape[0]
    finally:
        if browser is not None:
            browser.close()
        stop_process_group(server)
    assert server.returncode == 0, log.read_text()  # SIGTERM stops the server cleanly
