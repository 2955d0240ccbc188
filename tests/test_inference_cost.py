"""The full-size inference cost table (``benchmarks/inference_cost.py``, meta device): it runs at a small size,
the lean mode's peak is below the default's at the same FLOPs, each mode keeps the weights the pipeline keeps, and
the video's FLOPs add up from the networks'."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_cost_table_at_a_small_size():
    cmd = [sys.executable, str(ROOT / "benchmarks" / "inference_cost.py"), "--height", "128", "--width", "256",
           "--frames", "8", "--window", "6", "--overlap", "2", "--steps", "5"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-3000:]
    line = json.loads(run.stdout.strip().splitlines()[-1])
    assert line["peak_gib"]["lean"] < line["peak_gib"]["default"]
    default, lean = line["stages"]["default"], line["stages"]["lean"]
    assert set(default) == set(lean) == {"encode", "unet", "decode"}
    assert len({s["weights"] for s in default.values()}) == 1  # every network stays on the device
    assert lean["decode"]["weights"] < lean["encode"]["weights"] < lean["unet"]["weights"]  # pmap; +SVD VAE, CLIP; +UNet
    assert lean["decode"]["activations"] < default["decode"]["activations"]  # frame-local blocks frame by frame
    assert lean["encode"]["activations"] < default["encode"]["activations"]  # encoders frame by frame
    for mode in (default, lean):
        for s in mode.values():
            assert abs(s["total"] - s["weights"] - s["video_maps"] - s["inputs"] - s["activations"]) < 0.01
    for stage in default:  # the lean mode does the same work, in smaller pieces
        assert lean[stage]["tflop"] == pytest.approx(default[stage]["tflop"], rel=1e-6)

    flops = line["tflop"]
    per = flops["per_frame"]
    assert per["clip"] > 0 and per["decoder"] > 0
    assert per["prior_encoders"] > per["svd_encoder_video"]  # the SVD encoder on the disparity, and the residual one
    # windows [0, 6) and [4, 8): 10 frame-passes over 8 frames; diff takes 5 of them, with 12 input channels
    assert per["unet_diff"] == pytest.approx(5 * per["unet_determ"], rel=0.02)
    assert per["unet_determ"] * 8 == pytest.approx(default["unet"]["tflop"] * (1 + 4 / 6), rel=0.05)  # window 6 + 4
    for variant in ("determ", "diff"):
        assert sum(flops["share"][variant].values()) == pytest.approx(1.0, abs=1e-3)
    assert flops["video"]["diff"] > flops["video"]["determ"]
    assert flops["precision"]["decoder"] == "float32" and flops["precision"]["unet"] == "float16"
    assert sum(flops["unet_parts"].values()) == pytest.approx(1.0, abs=1e-3)
    assert 0 < flops["unet_parts"]["cross_attention"] < flops["unet_parts"]["self_attention"]
