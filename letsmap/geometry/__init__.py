"""Geometry kernel: poses, pinhole cameras, warps, rays, volume rendering and voxel grids.

Pure, batched torch functions (leading batch dims; no Python loops over pixels, rays or voxels).
Full text and diagrams: ``docs/geometry.md``.

Conventions (fixed for the whole project)
-----------------------------------------
- Camera frame: x right, y down, z forward. Depth = camera-frame z; ray distance = length along
  a unit ray (``distance_to_depth`` converts).
- Poses are X-to-world 4x4 (camera-to-world, ego-to-world). The relative pose a->b, mapping
  points of frame a into frame b, is ``inv(pose_b) @ pose_a``, computed in float64
  (``relative_pose``). The ego frame is whatever rig frame a dataset uses; geometry only sees
  camera frames via ``cam_to_world = ego_to_world @ cam_to_ego``.
- Reference frame (BEV map and voxel grid): camera 0 at timestep 0 of the window.
- Pixels: (u, v) = (column, row), centre at integers, pixel (u, v) covers [u-0.5, u+0.5];
  grid_sample always with ``align_corners=False``, x_n = (2u + 1) / W - 1.
- Voxel grids: features ``[B, F, Y, Z, X]``, axis-aligned in the reference camera frame,
  described by ``VoxelGridSpec``; grid_sample coordinates are (x_n, z_n, y_n).
- BEV: ``bev[r, c]``, z = z_max - (r + 0.5) * res (row 0 farthest), x = x_min + (c + 0.5) * res
  (left to right = camera +x); maps are ``[B, F, rows, cols]``; ``BevSpec``; 255 = void.
- Validity masks are bool with the values' shape and a channel dim of 1 (``Masked``).

Public API
----------
se3:        make_pose, axis_angle_to_rotation, invert_pose, compose_poses, relative_pose, transform_points
camera:     Projection, intrinsics_matrix, resize_intrinsics, crop_intrinsics, project, backproject, pixel_grid
sampling:   Masked, pixels_to_grid, in_image, sample_pixels, grid_sample_float32
warp:       inverse_warp, composite_warp (colours along ray samples), forward_warp (soft z-buffer splatting)
rays:       ray_directions, distance_to_depth, sample_patches, sample_along_rays, ray_points
rendering:  render_weights, expected_depth, expected_values, opacity, render_samples
bev:        BevSpec (cell_centres, kitti360_skyeye)
voxels:     VoxelGridSpec (centres, normalise, bev_spec, kitti360_skyeye), lift_uniform,
            lift_feature_image, resample_grid, collapse_perspective, collapse_bev, columns_in_view
chunking:   map_chunks
"""

from letsmap.geometry.bev import BevSpec
from letsmap.geometry.camera import (
    Projection,
    backproject,
    crop_intrinsics,
    intrinsics_matrix,
    pixel_grid,
    project,
    resize_intrinsics,
)
from letsmap.geometry.chunking import map_chunks
from letsmap.geometry.rays import distance_to_depth, ray_directions, ray_points, sample_along_rays, sample_patches
from letsmap.geometry.rendering import (
    expected_depth,
    expected_values,
    opacity,
    render_samples,
    render_weights,
)
from letsmap.geometry.sampling import Masked, grid_sample_float32, in_image, pixels_to_grid, sample_pixels
from letsmap.geometry.se3 import (
    axis_angle_to_rotation,
    compose_poses,
    invert_pose,
    make_pose,
    relative_pose,
    transform_points,
)
from letsmap.geometry.voxels import (
    VoxelGridSpec,
    collapse_bev,
    collapse_perspective,
    columns_in_view,
    lift_feature_image,
    lift_uniform,
    resample_grid,
)
from letsmap.geometry.warp import composite_warp, forward_warp, inverse_warp

__all__ = [
    "BevSpec",
    "Masked",
    "Projection",
    "VoxelGridSpec",
    "axis_angle_to_rotation",
    "backproject",
    "collapse_bev",
    "collapse_perspective",
    "compose_poses",
    "crop_intrinsics",
    "distance_to_depth",
    "expected_depth",
    "expected_values",
    "forward_warp",
    "grid_sample_float32",
    "in_image",
    "intrinsics_matrix",
    "invert_pose",
    "inverse_warp",
    "composite_warp",
    "columns_in_view",
    "lift_feature_image",
    "lift_uniform",
    "make_pose",
    "map_chunks",
    "opacity",
    "pixel_grid",
    "pixels_to_grid",
    "project",
    "ray_directions",
    "ray_points",
    "relative_pose",
    "render_samples",
    "render_weights",
    "resample_grid",
    "resize_intrinsics",
    "sample_along_rays",
    "sample_patches",
    "sample_pixels",
    "transform_points",
]
