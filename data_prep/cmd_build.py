"""Build schema-v1 training shards of one raw dataset: python -m data_prep build DATASET --root RAW --out SHARDS

Writes SHARDS/DATASET/<split>-%06d.tar and SHARDS/DATASET/manifest.json. Frames are cover-resized and
centre-cropped to --height x --width with exact intrinsics; video datasets are cut into non-overlapping
clips of at most --clip-len frames. Reruns skip shards that are complete and verified.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from pathlib import Path

from data_prep.build import BuildOptions, BuildResult, WorkerDied, build
from data_prep.readers import DATASETS, LayoutError, get_reader


def add_common_arguments(parser: argparse.ArgumentParser, default_shard_frames: int = 1000) -> None:
    """Options shared by ``build`` and ``synthetic``."""
    parser.add_argument("--out", required=True, type=Path, help="shard root; writes OUT/<dataset>/")
    parser.add_argument("--height", type=int, default=320, help="stored frame height (default 320)")
    parser.add_argument("--width", type=int, default=640, help="stored frame width (default 640)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes, each writes whole shards")
    parser.add_argument("--shard-frames", type=int, default=default_shard_frames,
                        help=f"target frames per shard (whole clips; default {default_shard_frames})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", choices=DATASETS, help=" | ".join(DATASETS))
    parser.add_argument("--root", required=True, type=Path, help="the dataset's raw folder as distributed")
    parser.add_argument("--split", default="train", help="split to build (default train)")
    parser.add_argument("--clip-len", type=int, default=150, help="max frames per clip (default 150)")
    parser.add_argument("--retry-skipped", action="store_true",
                        help="rebuild the shards that skipped frames last time (after repairing their files)")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="reader option (repeatable; VALUE parsed as JSON when it can be, e.g. "
                             "--option baseline=0.065)")
    add_common_arguments(parser)


def parse_options(items: list[str]) -> dict:
    """``["k=v", ...]`` -> ``{k: json-or-str v}``; ``ValueError`` naming a malformed ``--option``."""
    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"--option {item!r}: expected KEY=VALUE with KEY a Python identifier")
        try:
            options[key] = json.loads(value)
        except ValueError:
            options[key] = value
    return options


def print_summary(result: BuildResult, out_dir: Path, file=None) -> None:
    """Shards written/reused, totals and skipped frames by reason (to ``file``, default stdout)."""
    file = file or sys.stdout
    m = result.manifest
    split = m["build"]["split"]
    t = m["splits"][split]["totals"]
    print(f"{m['dataset']}/{split}: {t['shards']} shards ({result.built} built, {result.reused} reused), "
          f"{t['samples']} samples, {t['frames']} frames, {t['bytes'] / 1e6:.1f} MB -> {out_dir}", file=file)
    total = sum(result.skipped.values())
    if total:
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(result.skipped.items()))
        print(f"skipped frames: {total} ({reasons}); examples in {out_dir / 'manifest.json'}", file=file)
    else:
        print("skipped frames: 0", file=file)
    if result.skipped_inputs:
        first = result.skipped_inputs[0]
        print(f"skipped inputs while listing: {len(result.skipped_inputs)} (e.g. {first['input']}: {first['reason']}); "
              f"all in {out_dir / 'manifest.json'} (splits.{split}.skipped_inputs)", file=file)


def options_from_args(args: argparse.Namespace, **extra) -> BuildOptions:
    return BuildOptions(split=extra.get("split", getattr(args, "split", "train")),
                        clip_len=extra.get("clip_len", getattr(args, "clip_len", 150)), height=args.height,
                        width=args.width, shard_frames=args.shard_frames, workers=args.workers,
                        progress=not args.no_progress, retry_skipped=getattr(args, "retry_skipped", False))


def check_option_names(cls: type, options: dict) -> None:
    """``ValueError`` naming an ``--option`` KEY that ``cls.__init__`` does not take, and the ones it does."""
    params = inspect.signature(cls.__init__).parameters
    known = [n for n, p in params.items()
             if n not in ("self", "root", "split") and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    unknown = sorted(set(options) - set(known))
    if unknown and not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        raise ValueError(f"--option {unknown[0]}=...: not an option of this reader; expected one of: "
                         f"{', '.join(known) or '(none)'}")


def run(args: argparse.Namespace) -> int:
    try:
        cls, options = get_reader(args.dataset), parse_options(args.option)
        check_option_names(cls, options)
        reader = cls(args.root, split=args.split, **options)
    except (ValueError, TypeError, ImportError) as exc:
        print(f"error: {args.dataset}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    try:
        result = build(reader, args.out, options_from_args(args))
    except LayoutError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"error: {args.dataset}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except (OSError, WorkerDied) as exc:  # a folder that cannot be listed, a full disk, a killed worker: one line
        print(f"error: {args.dataset}: {exc}", file=sys.stderr)
        return 1
    print_summary(result, Path(args.out) / reader.name)
    if result.manifest["splits"][args.split]["totals"]["frames"] == 0:
        print(f"error: no frame of {args.dataset}/{args.split} could be written", file=sys.stderr)
        return 1
    return 0
