"""Raw-dataset readers, one module per dataset; each module defines ``READER``, a :class:`Reader` subclass."""

from __future__ import annotations

import importlib

from .base import CorruptFrame, LayoutError, RawFrame, Reader, SequenceRef, safe_name

DATASETS = (
    "3dkenburns", "dynamic_replica", "gta_sfm", "hypersim", "irs", "matrixcity", "midair",
    "mvs_synth", "spring", "structured3d", "synthia", "tartanair", "urbansyn", "vkitti2",
)


def module_name(dataset: str) -> str:
    """Python module for a dataset name (``3dkenburns`` -> ``kenburns3d``, others unchanged)."""
    return "kenburns3d" if dataset == "3dkenburns" else dataset


def get_reader(dataset: str) -> type[Reader]:
    """The reader class of ``dataset``; ``ValueError`` listing the known names otherwise."""
    if dataset not in DATASETS:
        raise ValueError(f"unknown DATASET {dataset!r}; expected one of: {' '.join(DATASETS)}")
    return importlib.import_module(f"{__name__}.{module_name(dataset)}").READER


__all__ = ["DATASETS", "CorruptFrame", "LayoutError", "RawFrame", "Reader", "SequenceRef", "get_reader", "safe_name"]
