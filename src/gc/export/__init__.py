"""Exports: point-map npz (released format, streamed), the Prediction read back from one, PLY and GLB point
clouds, camera frusta, colour-mapped disparity videos."""

from .disparity_video import colorize_disparity, disparity_range, write_disparity_video
from .frusta import frustum_corners, frustum_depth, frustum_segments
from .glb import GLTF_FROM_OPENCV, write_glb
from .npz import StreamingNpzWriter, iter_npz_rows, npz_is_complete, read_npz_header
from .ply import read_ply, read_ply_header, write_ply
from .points import colors_to_uint8, srgb_to_linear_uint8, valid_points
from .prediction import (
    PREDICTION_KINDS,
    Prediction,
    PredictionError,
    frame_selection,
    frame_selection_text,
    read_prediction,
)

__all__ = [
    "GLTF_FROM_OPENCV",
    "PREDICTION_KINDS",
    "Prediction",
    "PredictionError",
    "StreamingNpzWriter",
    "colorize_disparity",
    "colors_to_uint8",
    "disparity_range",
    "frame_selection",
    "frame_selection_text",
    "frustum_corners",
    "frustum_depth",
    "frustum_segments",
    "iter_npz_rows",
    "npz_is_complete",
    "read_npz_header",
    "read_ply",
    "read_ply_header",
    "read_prediction",
    "srgb_to_linear_uint8",
    "valid_points",
    "write_disparity_video",
    "write_glb",
    "write_ply",
]
