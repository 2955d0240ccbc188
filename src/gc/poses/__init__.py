"""Camera poses and 3D/4D reconstruction from predicted point maps.

Pipeline (``estimate_cameras``): intrinsics from the point maps (least squares) or given; 2D tracks on
the static background (built-in pyramidal Lucas-Kanade in shifted windows of 12 frames with 6
overlapping, or external CoTracker/SpaTracker tracks), dynamic-object masks excluded; each track point
lifted with the predicted depth; per-frame poses optimised on the cross-frame reprojection (+ depth)
error under a robust loss (supplement, "Camera Pose Estimation"). Then ``fuse_point_maps`` builds a
voxelised static cloud and per-frame dynamic points; ``writers`` export COLMAP text, npz/JSON and PLY.
"""

from .fusion import FusedCloud, fuse_point_maps, voxel_downsample
from .intrinsics import estimate_intrinsics
from .io import Prediction, load_frames, load_masks, load_prediction, load_tracks
from .metrics import align_sim3, trajectory_errors
from .observations import Observations, build_observations
from .optimize import PoseConfig, PoseResult, optimize_poses
from .reconstruct import CameraEstimate, ReconstructConfig, estimate_cameras
from .tracks import LKConfig, Tracks, make_windows, mask_tracks, track_lk
from .writers import write_colmap, write_ply, write_poses, write_reconstruction

__all__ = [
    "CameraEstimate", "FusedCloud", "LKConfig", "Observations", "PoseConfig", "PoseResult", "Prediction",
    "ReconstructConfig", "Tracks", "align_sim3", "build_observations", "estimate_cameras", "estimate_intrinsics",
    "fuse_point_maps", "load_frames", "load_masks", "load_prediction", "load_tracks", "make_windows", "mask_tracks",
    "optimize_poses", "track_lk", "trajectory_errors", "voxel_downsample", "write_colmap", "write_ply", "write_poses",
    "write_reconstruction",
]
