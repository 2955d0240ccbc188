"""Benchmark ground truth in the released evaluation layout: one builder module per benchmark NAME.

``get_builder(NAME)`` returns the :class:`~data_prep.benchmarks.common.BenchmarkBuilder` subclass;
:func:`~data_prep.benchmarks.writer.build_benchmark` writes ``<out>/<NAME>/``.
"""

from __future__ import annotations

import importlib

from .common import BenchmarkBuilder, Clip, GTFrame

NAMES = ("gmu_kitchens", "scannet", "ddad", "kitti", "monkaa", "sintel", "diode")


def get_builder(name: str) -> type[BenchmarkBuilder]:
    """The builder class of benchmark ``name``; ``ValueError`` listing the known names otherwise."""
    if name not in NAMES:
        raise ValueError(f"unknown benchmark NAME {name!r}; expected one of: {' '.join(NAMES)}")
    return importlib.import_module(f"{__name__}.{name}").BUILDER


__all__ = ["NAMES", "BenchmarkBuilder", "Clip", "GTFrame", "get_builder"]
