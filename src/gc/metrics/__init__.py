"""Point-map and depth metrics with the paper's video-level alignment (torchmetrics, DDP-safe)."""

from .functional import affine_depth_errors, depth_frame_errors, point_frame_errors, point_map_errors
from .video_metrics import AffineDepthMetrics, PointMapMetrics

__all__ = [
    "AffineDepthMetrics",
    "PointMapMetrics",
    "affine_depth_errors",
    "depth_frame_errors",
    "point_frame_errors",
    "point_map_errors",
]
