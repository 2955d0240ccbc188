"""Pure tensor geometry: cameras, point maps, representations, normals, alignment (no Lightning)."""

from .alignment import lstsq_scale, lstsq_scale_shift
from .cameras import (
    CoverCrop,
    cover_crop_params,
    crop_intrinsics,
    focal_to_fov,
    fov_to_focal,
    intrinsics_from_fov,
    intrinsics_ok,
    intrinsics_to_matrix,
    matrix_to_intrinsics,
    resize_intrinsics,
)
from .normalization import clip_scale, normalize_clip_scale
from .normals import points_to_normals
from .points import (
    depth_to_disparity,
    depth_to_points,
    disparity_to_depth,
    normalize_disparity,
    pixel_grid,
    points_to_depth,
    ray_distance_to_depth,
    ray_norm,
)
from .representation import (
    LOG_Z_MAX,
    cuboid_to_points,
    decoupled_to_points,
    imap_from_intrinsics,
    imap_to_nf,
    nf_from_points,
    nf_to_imap,
    nf_to_points,
    points_to_cuboid,
    points_to_decoupled,
    ray_uv,
    safe_log_depth,
)

__all__ = [name for name in dir() if not name.startswith("_")]
