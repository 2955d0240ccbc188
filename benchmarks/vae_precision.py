"""Log-depth error of the point-map VAE decoder in bf16, against the same decoder in fp32.

Three ways to run one decode of the same latents: full fp32 (the reference), bf16 autocast everywhere, and a
bf16 trunk with the heads (``out_blocks`` + ``time_conv_outs``: log z, the ray map and the mask) in fp32.
Reports the log-depth error of each (mean / max over valid pixels, as a relative depth error
``exp(|d log z|) - 1``) and the mask decisions that flip. Runs on the CPU with a tiny model (``--vae`` takes
a trained export, e.g. a quickstart ``vae_stage1`` run's ``export/``), or on a GPU with ``--device cuda``.

    python benchmarks/vae_precision.py [--vae RUN/export] [--size 64 128] [--device cpu]

Prints a table, then one JSON line.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcrafter.data.targets import make_targets  # noqa: E402
from gcrafter.models import PointMapVAE, load_svd_vae  # noqa: E402
from gcrafter.models.pmap_decoder import PMapTemporalDecoder  # noqa: E402
from gcrafter.models.tiny import TINY_SVD_VAE  # noqa: E402
from tests.vae_fixtures import TINY_PMAP_VAE, compact_batch  # noqa: E402


@contextlib.contextmanager
def fp32_heads(decoder: PMapTemporalDecoder, device_type: str):
    """Run the decoder's heads (and their temporal convolutions) outside autocast, in fp32."""
    head_forward = PMapTemporalDecoder._head_forward
    time_convs = list(decoder.time_conv_outs)
    originals = [conv.forward for conv in time_convs]

    def head_fp32(head, x, indicator):
        with torch.autocast(device_type, enabled=False):
            return head_forward(head, x.float(), indicator)

    def conv_fp32(original, x):
        with torch.autocast(device_type, enabled=False):
            return original(x.float())

    PMapTemporalDecoder._head_forward = staticmethod(head_fp32)
    for conv, original in zip(time_convs, originals):
        conv.forward = functools.partial(conv_fp32, original)
    try:
        yield
    finally:
        PMapTemporalDecoder._head_forward = staticmethod(head_forward)
        for conv, original in zip(time_convs, originals):
            conv.forward = original


@torch.no_grad()
def decode(vae: PointMapVAE, z: torch.Tensor, mode: str, device_type: str) -> list[torch.Tensor]:
    """Heads ``[B*T, 1, H, W]`` of one decode in ``mode``: fp32 | bf16 | bf16_fp32_heads."""
    if mode == "fp32":
        return [h.float() for h in vae.decode(z, num_frames=1)]
    heads = fp32_heads(vae.decoder, device_type) if mode == "bf16_fp32_heads" else contextlib.nullcontext()
    with heads, torch.autocast(device_type, dtype=torch.bfloat16):
        return [h.float() for h in vae.decode(z, num_frames=1)]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vae", type=Path, default=None, help="an export directory with point_map_vae/ (default: tiny random)")
    ap.add_argument("--size", type=int, nargs=2, default=[64, 128], metavar=("H", "W"))
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    torch.manual_seed(0)
    svd_vae = load_svd_vae(svd_dir=None, tiny_config=dict(TINY_SVD_VAE)).to(device).eval()
    if args.vae is not None:
        vae = PointMapVAE.from_pretrained(args.vae / "point_map_vae")
    else:
        vae = PointMapVAE(**TINY_PMAP_VAE)
    vae = vae.to(device).eval()
    batch = compact_batch(B=args.batch, T=1, H=args.size[0], W=args.size[1])
    targets = make_targets(batch)
    disp = targets["disp"].flatten(0, 1)[:, None].expand(-1, 3, -1, -1).contiguous().to(device)  # [B, 3, H, W]
    with torch.no_grad():
        posterior = svd_vae.encode(disp).latent_dist
        z = vae.encode(targets["vae_input"].flatten(0, 1).to(device), posterior).mode()  # [B, 4, h, w]
    mask = targets["mask"].flatten(0, 1).to(device)  # [B, H, W]
    ref = decode(vae, z, "fp32", device.type)
    rows, headline = [], {}
    for mode in ("bf16", "bf16_fp32_heads"):
        out = decode(vae, z, mode, device.type)
        dlogz = (out[1][:, 0] - ref[1][:, 0]).abs()[mask]  # log z head
        rel = torch.expm1(dlogz)
        flips = ((out[-1][:, 0] > 0) != (ref[-1][:, 0] > 0)).float().mean()
        rows.append((mode, float(rel.mean()), float(rel.max()), float(flips)))
        headline[f"{mode}_depth_rel_err_mean"] = round(float(rel.mean()), 6)
        headline[f"{mode}_depth_rel_err_max"] = round(float(rel.max()), 6)
    print(f"point-map VAE decode at {args.size[0]}x{args.size[1]}, batch {args.batch}, {device.type}, "
          f"{'export ' + str(args.vae) if args.vae else 'tiny random VAE'}; error against the fp32 decode")
    print(f"{'mode':<18}{'depth rel err mean':>20}{'max':>12}{'mask flips':>12}")
    for mode, mean, mx, flips in rows:
        print(f"{mode:<18}{mean:>20.2e}{mx:>12.2e}{flips:>12.4f}")
    print(json.dumps(headline))
    return headline


if __name__ == "__main__":
    main()
