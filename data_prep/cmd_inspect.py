"""Summarise shard sets and draw a contact sheet: python -m data_prep inspect PATH

PATH is one dataset folder (holding *.tar) or a root of several. Prints counts per split, resolution,
clip lengths, depth-range and intrinsics statistics (read from every meta.json) and writes a contact-sheet
PNG (RGB | depth colour map | valid mask) of a few samples per dataset. Every unreadable shard and member
found is named (``--verify`` reads and decodes every member; by default only the frames drawn are decoded),
and the sheet is drawn from the readable samples. Exit code 1 when no sample at all is readable.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from data_prep.inspection import command_dataset_dirs, inspect_dataset, render_sheet


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", type=Path, help="a dataset shard folder or a root of several")
    parser.add_argument("--samples", type=int, default=4, help="contact-sheet rows per dataset (default 4)")
    parser.add_argument("--sheet", type=Path, default=Path("contact_sheet.png"),
                        help="contact-sheet PNG to write (default ./contact_sheet.png); '' for none")
    parser.add_argument("--verify", action="store_true",
                        help="read and decode every member of every sample (slow), naming each unreadable one")


def run(args: argparse.Namespace) -> int:
    folders = command_dataset_dirs(args.path)
    if folders is None:
        return 2
    sheets = []
    totals = [0, 0]
    for folder in folders:
        stats, kept = inspect_dataset(folder, args.samples, verify=args.verify)
        print(f"== {stats.name} ({folder})")
        width = max(len(k) for k, _ in stats.rows())
        for key, value in stats.rows():
            print(f"  {key:<{width}}  {value}")
        for line in stats.unreadable:
            print(f"  unreadable: {line}")
        totals[0] += sum(stats.samples.values())
        totals[1] += sum(stats.frames.values())
        if kept and str(args.sheet):
            sheets.append(render_sheet(kept))
    print(f"total: {len(folders)} datasets, {totals[0]} samples, {totals[1]} frames")
    if totals[0] == 0:
        print(f"error: no readable sample under {args.path}", file=sys.stderr)
        return 1
    if sheets and str(args.sheet) not in ("", "."):
        width = max(s.shape[1] for s in sheets)
        sheet = np.concatenate([np.pad(s, ((0, 0), (0, width - s.shape[1]), (0, 0))) for s in sheets], axis=0)
        args.sheet.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(args.sheet), sheet):
            print(f"error: could not write {args.sheet}", file=sys.stderr)
            return 1
        print(f"contact sheet: {args.sheet}")
    return 0
