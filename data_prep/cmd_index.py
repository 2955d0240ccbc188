"""Write the member index of every shard that lacks one (or whose index is stale): python -m data_prep index PATH

PATH is one dataset folder (holding *.tar) or a root of several. Shards built by this version of data_prep
already have ``<shard>.tar.index.json``; this command adds it to shards built before, or to shards copied
without it. Training reads a shard without an index too, but whole (every member's bytes). A shard that
its folder's manifest.json lists with another size or SHA-256 (a copy cut short, which reads as a valid,
shorter tar) is named and not indexed: rebuild it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from data_prep.inspection import command_dataset_dirs
from data_prep.shards.manifest import read_manifest, record_mismatch
from gcrafter.data.tario import index_path, write_index


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", type=Path, help="a dataset shard folder or a root of several")


def _current(tar: Path) -> bool:
    try:
        return json.loads(index_path(tar).read_bytes()).get("bytes") == tar.stat().st_size
    except (OSError, ValueError):
        return False


def _records(folder: Path) -> dict[str, dict]:
    """``{shard name: manifest record}`` of a dataset folder (empty without a readable manifest)."""
    try:
        manifest = read_manifest(folder) or {}
    except ValueError as exc:
        print(f"warning: {exc}; indexing its shards without checking them against it", file=sys.stderr)
        return {}
    return {r["name"]: r for r in manifest.get("shards", []) if isinstance(r, dict) and "name" in r}


def run(args: argparse.Namespace) -> int:
    folders = command_dataset_dirs(args.path)
    if folders is None:
        return 2
    written = kept = failed = 0
    for folder in folders:
        records = _records(folder)
        for tar in sorted(folder.glob("*.tar")):
            if _current(tar):
                kept += 1
                continue
            why = record_mismatch(tar, records[tar.name]) if tar.name in records else None
            if why is not None:  # a copy cut short reads as a valid, shorter tar: indexing it would hide the loss
                print(f"error: {tar}: not indexed: {why}; rebuild it with "
                      "the same `python -m data_prep build` command (complete shards are kept)", file=sys.stderr)
                failed += 1
                continue
            written_now = _index(tar)
            written += written_now
            failed += not written_now
    print(f"member indexes: {written} written, {kept} already current, {failed} unreadable shards")
    return 1 if failed else 0


def _index(tar: Path) -> bool:
    """Write ``tar``'s member index; False (named on stderr) when it cannot be read."""
    try:
        write_index(tar)
    except Exception as exc:  # an unreadable tar: named, the others are still indexed
        print(f"error: {tar}: cannot index ({exc})", file=sys.stderr)
        return False
    return True
