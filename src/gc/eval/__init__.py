"""Benchmark evaluation: GT and prediction readers, the paper's protocol (Tables 1-2), reports and tables."""

from .gt import ClipEntry, GTClip, GTError, load_gt, read_filename_list
from .predictions import Prediction, PredictionError, load_prediction
from .protocol import MAX_DEPTH, WEIGHTED, ProtocolConfig, evaluate_benchmark, evaluate_clip
from .report import TABLES, average_ranks, load_report, make_table, write_report

__all__ = [
    "MAX_DEPTH", "TABLES", "WEIGHTED", "ClipEntry", "GTClip", "GTError", "Prediction", "PredictionError",
    "ProtocolConfig", "average_ranks", "evaluate_benchmark", "evaluate_clip", "load_gt", "load_prediction",
    "load_report", "make_table", "read_filename_list", "write_report",
]
