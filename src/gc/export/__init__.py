"""Exports: point-map npz (released format, streamed), PLY point clouds, colour-mapped disparity videos."""

from .disparity_video import colorize_disparity, disparity_range, write_disparity_video
from .npz import StreamingNpzWriter, npz_is_complete, read_npz_header
from .ply import read_ply, read_ply_header, write_ply

__all__ = [
    "StreamingNpzWriter",
    "colorize_disparity",
    "disparity_range",
    "npz_is_complete",
    "read_npz_header",
    "read_ply",
    "read_ply_header",
    "write_disparity_video",
    "write_ply",
]
