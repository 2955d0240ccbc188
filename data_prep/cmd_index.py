"""Write the member index of every shard that lacks one (or whose index is stale): python -m data_prep index PATH

PATH is one dataset folder (holding *.tar) or a root of several. Shards built by this version of data_prep
already have ``<shard>.tar.index.json``; this command adds it to shards built before, or to shards copied
without it. Training reads a shard without an index too, but whole (every member's bytes).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from data_prep.inspection import command_dataset_dirs
from gcrafter.data.tario import index_path, write_index


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", type=Path, help="a dataset shard folder or a root of several")


def _current(tar: Path) -> bool:
    try:
        return json.loads(index_path(tar).read_bytes()).get("bytes") == tar.stat().st_size
    except (OSError, ValueError):
        return False


def run(args: argparse.Namespace) -> int:
    folders = command_dataset_dirs(args.path)
    if folders is None:
        return 2
    written = kept = failed = 0
    for tar in (t for folder in folders for t in sorted(folder.glob("*.tar"))):
        if _current(tar):
            kept += 1
            continue
        try:
            write_index(tar)
        except Exception as exc:  # an unreadable tar: named, the others are still indexed
            print(f"error: {tar}: cannot index ({exc})", file=sys.stderr)
            failed += 1
            continue
        written += 1
    print(f"member indexes: {written} written, {kept} already current, {failed} unreadable shards")
    return 1 if failed else 0
