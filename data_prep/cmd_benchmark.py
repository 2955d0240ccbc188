"""Build benchmark ground truth (GC's evaluation layout) for one of the seven benchmarks.

``python -m data_prep benchmark NAME --root RAW --out BENCH`` writes ``BENCH/NAME/filename_list.txt``,
``BENCH/NAME/<seq>/<st>_<ed>_{rgb.mp4,data.hdf5}`` and ``BENCH/NAME/benchmark.json`` (build options, clip
count, failed clips). Layouts and choices: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import logging

from data_prep.benchmarks import NAMES, get_builder
from data_prep.benchmarks.writer import build_benchmark
from data_prep.readers.base import LayoutError

log = logging.getLogger("data_prep.benchmark")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``benchmark``: NAME, --root, --out, --limit-clips, --no-progress, and per-benchmark flags."""
    parser.add_argument("name", metavar="NAME", choices=NAMES, help=f"one of: {' '.join(NAMES)}")
    parser.add_argument("--root", required=True, help="the raw dataset folder (layout in docs/evaluation.md)")
    parser.add_argument("--out", required=True, help="benchmark root; clips go to OUT/NAME/")
    parser.add_argument("--limit-clips", type=int, default=None, help="only the first N clips (quick checks)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    for name in NAMES:
        get_builder(name).add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Build one benchmark; 0 when every clip was written, 1 when some failed, 2 for a bad layout or flag."""
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cls = get_builder(args.name)
    try:
        builder = cls(args.root, **cls.options_from_args(args))
        report = build_benchmark(builder, args.out, limit_clips=args.limit_clips, progress=not args.no_progress)
    except (LayoutError, ValueError) as e:
        log.error("%s", e)
        return 2
    log.info("%s: wrote %d clips to %s (%d failed)", args.name, len(report.written), report.out_dir, len(report.failed))
    for video, reason in report.failed.items():
        log.error("failed clip %s: %s", video, reason)
    return 1 if report.failed else 0
