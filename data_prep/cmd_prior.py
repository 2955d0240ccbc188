"""Precompute a per-frame geometry prior into shards: python -m data_prep prior SHARDS/DATASET --model {moge,synthetic}

Adds schema-v1 prior members to every sample of every shard listed in SHARDS/DATASET/manifest.json:
NNN.prior.png (the depth codec, range in meta.prior.depth_range, 0 = invalid), meta.prior.nf = [[nfx, nfy], ...]
per frame (the released intrinsic fit) and meta.prior.model. Shards are rewritten atomically one by one and the
manifest updated after each; a rerun skips shards whose samples already hold this model's prior (resumable).
`synthetic` is a simulated prior made from the ground truth (tests and quickstart), never a real model's output.
Samples that cannot be decoded keep no prior; they are counted in the manifest's "prior" section and logged.
A shard that cannot be read whole (truncated, not a tar) is left as it is, named on stderr and listed in
"prior.unreadable_shards"; the others still get their priors, and the exit code is 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tarfile
import time
import zlib
from pathlib import Path

import numpy as np
import torch
import webdataset as wds
from tqdm import tqdm

from data_prep.cmd_build import parse_options
from data_prep.shards.codec import (
    CorruptMember,
    decode_depth,
    decode_depth_png,
    decode_meta,
    decode_rgb_jpeg,
    depth_range,
    encode_depth,
    encode_depth_png,
    encode_meta,
    member,
)
from data_prep.shards.manifest import (
    MANIFEST,
    read_manifest,
    shard_record,
    totals,
    write_json_atomic,
)
from data_prep.shards.writer import AtomicShardWriter
from gcrafter.models.priors import get_prior, prior_name, to_stored

log = logging.getLogger("data_prep.prior")

MODELS = ("moge", "synthetic")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset_dir", metavar="SHARDS/DATASET", type=Path,
                        help="a shard folder with manifest.json (written by data_prep build/synthetic)")
    parser.add_argument("--model", required=True, choices=MODELS, help="moge (MoGe v1) | synthetic (simulated)")
    parser.add_argument("--checkpoint", default=None, help="moge: local MoGe v1 checkpoint (model.pt)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                        help="device for the prior model (default: cuda when available)")
    parser.add_argument("--chunk-size", type=int, default=8, help="frames per MoGe forward (default 8)")
    parser.add_argument("--seed", type=int, default=0, help="synthetic: base seed, mixed with each clip key")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="extra prior option (repeatable), e.g. --option scale_jitter=0.2")
    parser.add_argument("--split", action="append", default=None,
                        help="only shards of this split (repeatable; default: all)")
    parser.add_argument("--overwrite", action="store_true", help="recompute priors that are already stored")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_prior(args: argparse.Namespace):
    """The prior of ``--model`` with its options."""
    options = parse_options(args.option)
    if args.model == "moge":
        return get_prior("moge", checkpoint=args.checkpoint, chunk_size=args.chunk_size, **options)
    return get_prior("synthetic", **options)


def decode_clip(sample: dict) -> tuple[dict, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``meta``, ``frames [T, 3, H, W]`` in [0, 1], ``depth``, ``mask [T, H, W]``, ``K [T, 4]`` of one sample."""
    key = sample.get("__key__", "?")
    if "meta.json" not in sample:
        raise CorruptMember(f"{key}: no meta.json")
    meta = decode_meta(sample["meta.json"], f"{key}/meta.json")
    dmin, dmax = meta["depth_range"]
    rgb, depth = [], []
    for i in range(len(meta["frame_ids"])):
        for kind in ("rgb.jpg", "depth.png"):
            if member(i, kind) not in sample:
                raise CorruptMember(f"{key}: member {member(i, kind)} missing")
        rgb.append(decode_rgb_jpeg(sample[member(i, "rgb.jpg")]))
        depth.append(decode_depth(decode_depth_png(sample[member(i, "depth.png")]), dmin, dmax))
    frames = torch.from_numpy(np.stack(rgb)).permute(0, 3, 1, 2).float() / 255.0  # [T, 3, H, W]
    depth_t = torch.from_numpy(np.stack(depth))  # [T, H, W]
    return meta, frames, depth_t, depth_t > 0, torch.tensor(meta["K"], dtype=torch.float32)


def add_prior(sample: dict, prior, model_name: str, device: str, seed: int) -> dict:
    """The sample with ``NNN.prior.png`` members and ``meta.prior``; raises on undecodable input."""
    meta, frames, depth, mask, K = decode_clip(sample)
    gt = {}
    if getattr(prior, "needs_ground_truth", False):
        g = torch.Generator().manual_seed(seed ^ zlib.crc32(sample["__key__"].encode()))
        gt = {"depth": depth.to(device), "mask": mask.to(device), "K": K.to(device), "generator": g}
    with torch.no_grad():
        points, pmask = prior(frames.to(device), **gt)
    pdepth, pmask, nf = to_stored(points.float().cpu(), pmask.cpu())  # [T, H, W], [T, H, W], [T, 2]
    if not torch.isfinite(nf).all():
        raise ValueError(f"{sample['__key__']}: the prior's intrinsic fit is not finite")
    d, m = pdepth.numpy(), pmask.numpy()
    lo, hi = depth_range(d, m)
    out = {k: v for k, v in sample.items() if not k.endswith(".prior.png")}  # --overwrite drops the old ones
    for i in range(d.shape[0]):
        out[member(i, "prior.png")] = encode_depth_png(encode_depth(d[i], m[i], lo, hi))
    meta["prior"] = {"depth_range": [lo, hi], "nf": [[float(a), float(b)] for a, b in nf.tolist()],
                     "model": model_name}
    out["meta.json"] = encode_meta(meta)
    return out


def strip_prior(sample: dict) -> dict:
    """The sample without prior members and ``meta.prior`` (a failed recomputation leaves no stale prior)."""
    out = {k: v for k, v in sample.items() if not k.endswith(".prior.png")}
    try:
        meta = json.loads(sample["meta.json"])
    except (KeyError, ValueError):
        return out  # an undecodable meta.json stays as it is (the loader counts it)
    if meta.pop("prior", None) is not None:
        out["meta.json"] = json.dumps(meta, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return out


def _has_prior(sample: dict, model_name: str) -> bool:
    try:
        meta = json.loads(sample["meta.json"])
    except (KeyError, ValueError):
        return False
    return meta.get("prior", {}).get("model") == model_name


def _samples(path: Path):
    """Raw samples (bytes) of a shard, in order."""
    return wds.WebDataset(str(path), shardshuffle=False, empty_check=False, handler=wds.reraise_exception)


def _frames(sample: dict) -> int:
    try:
        return len(json.loads(sample["meta.json"]).get("frame_ids", []))
    except (KeyError, ValueError):
        return 0


class UnreadableShard(OSError):
    """A shard that cannot be read whole (truncated, not a tar, missing): left as it is, named and counted."""


_REBUILD = "rebuild it with the same `python -m data_prep build` command (complete shards are kept), then rerun prior"


def process_shard(path: Path, prior, model_name: str, args: argparse.Namespace, bar, skipped: dict,
                  record: dict | None = None) -> int:
    """Rewrite one shard with priors; returns how many samples hold a prior. Skips a shard already done.
    :class:`UnreadableShard` (the file untouched) when the shard cannot be read whole or holds other samples
    than its manifest ``record`` says (fewer samples: a copy cut short at a sample boundary reads as a valid,
    shorter tar, and rewriting it would record the loss as the shard's new contents)."""
    try:
        samples = list(_samples(path))  # read fully before the atomic rewrite of the same path
    except (tarfile.TarError, OSError, ValueError) as exc:
        detail = " ".join(str(exc.args[0] if exc.args else exc).split())
        raise UnreadableShard(f"{path}: cannot be read ({type(exc).__name__}: {detail}); {_REBUILD}") from exc
    if record is not None and len(samples) != record.get("samples", len(samples)):
        raise UnreadableShard(f"{path}: holds {len(samples)} samples, its {MANIFEST} record {record['samples']} "
                              f"(cut short or changed since it was written); {_REBUILD}")
    if not args.overwrite and samples and all(_has_prior(s, model_name) for s in samples):
        bar.update(len(samples))
        return len(samples)
    done = 0
    with AtomicShardWriter(path) as writer:
        for s in samples:
            clean = {k: v for k, v in s.items() if k == "__key__" or not k.startswith("__")}
            try:
                clean = add_prior(clean, prior, model_name, args.device, args.seed)
                done += 1
            except (CorruptMember, ValueError) as exc:
                reason = type(exc).__name__
                skipped[reason] = skipped.get(reason, 0) + 1
                log.warning("%s: %s: no prior written (%s)", path.name, s.get("__key__"), exc)
                clean = strip_prior(clean)
            writer.write(clean, _frames(s))
            bar.update(1)
    return done


def update_manifest(dataset_dir: Path, manifest: dict, record: dict, prior_info: dict) -> None:
    """Replace one shard's record (bytes, sha256 change), refresh totals and the "prior" section."""
    manifest["shards"] = [{**s, **record} if s["name"] == record["name"] else s for s in manifest["shards"]]
    manifest["totals"] = totals(manifest["shards"])
    for split, info in manifest.get("splits", {}).items():
        info["totals"] = totals([s for s in manifest["shards"] if s.get("split") == split])
    manifest["prior"] = prior_info
    write_json_atomic(dataset_dir / MANIFEST, manifest)


def run(args: argparse.Namespace) -> int:
    dataset_dir = Path(args.dataset_dir)
    try:
        manifest = read_manifest(dataset_dir)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if manifest is None:
        print(f"error: {dataset_dir / MANIFEST} not found: expected a shard folder SHARDS/DATASET written by "
              "`python -m data_prep build` or `synthetic`", file=sys.stderr)
        return 2
    try:
        prior = build_prior(args)
    except (ValueError, TypeError) as exc:
        print(f"error: --model {args.model}: {exc}", file=sys.stderr)
        return 2
    if args.model == "moge":
        try:
            prior.load()
        except ImportError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    model_name = prior_name(prior)
    shards = [s for s in manifest["shards"] if args.split is None or s.get("split") in args.split]
    total = sum(s["samples"] for s in shards)
    skipped: dict[str, int] = {}
    with_prior = 0
    prior_info = {"model": model_name, "args": {"model": args.model, "checkpoint": args.checkpoint,
                                                "seed": args.seed, "options": parse_options(args.option)}}
    unreadable = []  # shards left as they are (named on stderr, counted in the manifest's prior section)
    with tqdm(total=total, desc=f"prior {args.model}", unit="clip", disable=args.no_progress) as bar:
        for rec in shards:
            path = dataset_dir / rec["name"]
            if not path.is_file():
                print(f"error: {path}: listed in {MANIFEST} but missing", file=sys.stderr)
                return 2
            try:
                done = process_shard(path, prior, model_name, args, bar, skipped, rec)
            except UnreadableShard as exc:  # one damaged shard never ends a run over all the others
                print(f"error: {exc}", file=sys.stderr)
                unreadable.append(rec["name"])
                bar.update(rec["samples"])
                continue
            with_prior += done
            prior_info.update(samples=with_prior, skipped={"total": sum(skipped.values()), "reasons": dict(skipped)},
                              unreadable_shards=list(unreadable), updated=time.strftime("%Y-%m-%dT%H:%M:%S"))
            update_manifest(dataset_dir, manifest, shard_record(path, rec["samples"], rec["frames"]), prior_info)
    if unreadable:  # also when no later shard rewrote the manifest
        manifest["prior"] = {**prior_info, "unreadable_shards": list(unreadable)}
        write_json_atomic(dataset_dir / MANIFEST, manifest)
    print(f"{dataset_dir}: prior '{model_name}' stored for {with_prior}/{total} clips in {len(shards)} shards"
          + (f"; {sum(skipped.values())} clips without prior ({skipped})" if skipped else "")
          + (f"; {len(unreadable)} unreadable shards left without prior ({', '.join(unreadable)})" if unreadable else ""))
    return 0 if (with_prior > 0 or total == 0) and not unreadable else 1
