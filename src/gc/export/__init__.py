"""Exports: point-map npz (released format, streamed), the Prediction read back from one, PLY point clouds,
colour-mapped disparity videos."""

from .disparity_video import colorize_disparity, disparity_range, write_disparity_video
from .npz import StreamingNpzWriter, npz_is_complete, read_npz_header
from .ply import read_ply, read_ply_header, write_ply
from .prediction import PREDICTION_KINDS, Prediction, PredictionError, read_prediction

__all__ = [
    "PREDICTION_KINDS",
    "Prediction",
    "PredictionError",
    "StreamingNpzWriter",
    "colorize_disparity",
    "disparity_range",
    "npz_is_complete",
    "read_npz_header",
    "read_ply",
    "read_ply_header",
    "read_prediction",
    "write_disparity_video",
    "write_ply",
]
