"""Render the built-in procedural dataset into shards: python -m data_prep synthetic --out SHARDS

Writes SHARDS/synthetic/train-*.tar (--sequences videos of --frames frames) and val-*.tar
(--val-sequences other scenes), with manifest.json. Geometry is exact (ray cast); sky is invalid; each
clip's meta.json also holds the ground-truth camera-to-world "poses". Deterministic for --seed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data_prep.build import WorkerDied, build
from data_prep.cmd_build import add_common_arguments, options_from_args, print_summary
from data_prep.synthetic import SyntheticReader


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sequences", type=int, default=8, help="training sequences (default 8)")
    parser.add_argument("--frames", type=int, default=24, help="frames per sequence (default 24)")
    parser.add_argument("--val-sequences", type=int, default=2, help="validation sequences, 0 for none (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    parser.add_argument("--clip-len", type=int, default=150, help="max frames per clip (default 150)")
    add_common_arguments(parser, default_shard_frames=24)


def run(args: argparse.Namespace) -> int:
    splits = [("train", args.sequences)] + ([("val", args.val_sequences)] if args.val_sequences > 0 else [])
    try:
        for split, n in splits:
            reader = SyntheticReader(split=split, sequences=n, frames=args.frames, seed=args.seed,
                                     height=args.height, width=args.width)
            result = build(reader, args.out, options_from_args(args, split=split, clip_len=args.clip_len))
            print_summary(result, Path(args.out) / reader.name)
    except ValueError as exc:
        print(f"error: synthetic: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except (OSError, WorkerDied) as exc:  # a full disk, a killed worker: one line naming the path, no traceback
        print(f"error: synthetic: {exc}", file=sys.stderr)
        return 1
    return 0
