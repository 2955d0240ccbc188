"""The training-step memory table (``benchmarks/train_memory.py``, meta device) at tiny size: one row per stage,
checkpointing mode and counted precision, in the stage's own precision; checkpointing and bf16 lower the peak; the
autocast emulation keeps what real autocast keeps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def test_memory_rows_of_a_vae_and_a_unet_stage():
    cmd = [sys.executable, str(ROOT / "benchmarks" / "train_memory.py"), "--tiny", "--stages", "vae2,unet2",
           "--checkpointing", "both"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-3000:]
    rows = json.loads(run.stdout.strip().splitlines()[-1])["rows"]
    key = {(r["stage"], r["checkpointing"], r["precision"]): r for r in rows}
    assert set(key) == {("vae2", c, "fp32") for c in (False, True)} | {
        ("unet2", c, p) for c in (False, True) for p in ("fp32", "bf16-mixed")}
    assert {r["trains_in"] for r in rows if r["stage"] == "vae2"} == {"32-true"}  # stage.precision, composed (conf/train.yaml)
    assert {r["trains_in"] for r in rows if r["stage"] == "unet2"} == {"bf16-mixed"}
    assert key["vae2", True, "fp32"]["peak_gib"] < key["vae2", False, "fp32"]["peak_gib"]
    for ck in (False, True):
        assert key["unet2", ck, "bf16-mixed"]["peak_gib"] < key["unet2", ck, "fp32"]["peak_gib"]
        assert 0 < key["unet2", ck, "fp32"]["trainable_m"] < 2  # temporal layers of the tiny UNet only
    for r in rows:
        assert r["peak_gib"] > r["weights_gib"] > 0
    # FLOPs per step: checkpointing recomputes forwards (more FLOPs for less memory); precision changes no FLOP
    assert key["vae2", True, "fp32"]["tflop_per_step"] > key["vae2", False, "fp32"]["tflop_per_step"] > 0
    for ck in (False, True):
        assert key["unet2", ck, "bf16-mixed"]["tflop_per_step"] == key["unet2", ck, "fp32"]["tflop_per_step"] > 0
    assert key["unet2", True, "fp32"]["tflop_per_step"] > key["unet2", False, "fp32"]["tflop_per_step"]


def test_emulated_autocast_holds_what_autocast_holds():
    """The emulation's mechanics against real (CPU) autocast: with CPU autocast's op lists (no float32 norms), a
    tiny UNet's forward keeps the same tensors for backward, to within 2 % (CUDA's lists add the float32 norms)."""
    import copy

    from benchmarks.live_bytes import LiveBytes
    from benchmarks.train_memory import emulated_autocast
    from gcrafter.models.edm import EDMDenoiser
    from gcrafter.models.tiny import unet_config
    from gcrafter.models.unet import UNetSpatioTemporalConditionModelVid2vid

    torch.manual_seed(0)
    unet = UNetSpatioTemporalConditionModelVid2vid(**unet_config(12)).train()
    g = torch.Generator().manual_seed(1)
    x, cond = torch.randn(1, 4, 4, 32, 32, generator=g), torch.randn(1, 4, 8, 32, 32, generator=g)
    emb = torch.randn(1, 4, unet.config.cross_attention_dim, generator=g)
    ids, sigma = torch.tensor([[7.0, 127.0, 0.02]]), torch.full((1,), 1.5)

    def forward(net):
        return EDMDenoiser(net)(x, sigma, cond, emb, ids).float().square().mean()

    with LiveBytes() as real, torch.autocast("cpu", dtype=torch.bfloat16):
        loss_real = forward(unet)
        held_real = real.current  # saved activations and autocast's weight casts
    low = copy.deepcopy(unet).to(torch.bfloat16)
    with LiveBytes() as emu, emulated_autocast(fp32_ops=()):
        loss_emu = forward(low)
        held_emu = emu.current + 2 * sum(p.numel() for p in unet.parameters())  # + the bf16 weights
    assert abs(held_emu - held_real) <= 0.02 * held_real
    assert abs(float(loss_emu) - float(loss_real)) <= 0.05 * float(loss_real)
