"""Which BEV cells camera 0 sees: visible, occluded (inside its frustum, behind a surface) or outside it.

The paper's labels (PanopticBEV's pipeline) leave the cells outside the camera's frustum unlabelled
and score the occluded ones; this layer lets the evaluation do both and also score visible cells
alone. Each cell's vertical column (ground to ``COLUMN_TOP`` above it) is sampled at a few heights
and projected into image_00 (level, ``camera_height`` above the flat ground): a column is inside the
frustum when some sample lands in the image in front of the camera, and visible when such a sample
is not behind the surface the depth map holds there.
"""

from __future__ import annotations

import numpy as np

from ..formats import OCCLUDED, OUTSIDE, VISIBLE
from .options import BevOptions

COLUMN_TOP = 1.0  # m above the ground: the highest point of a column that counts (a car hides the road behind it)
COLUMN_SAMPLES = 5
DEPTH_TOLERANCE = 0.25  # m: a sample this close in front of the surface, or behind it, still counts as seen


def bev_visibility(depth: np.ndarray, intrinsics: np.ndarray, options: BevOptions, camera_height: float
                   ) -> np.ndarray:
    """uint8 ``[rows, cols]`` VISIBLE / OCCLUDED / OUTSIDE for camera z-depth ``[H, W]`` (0 = no surface)."""
    height, width = depth.shape
    x = options.x_min + (np.arange(options.cols) + 0.5) * options.resolution  # [cols] lateral
    z = options.z_max - (np.arange(options.rows) + 0.5) * options.resolution  # [rows] forward, far first
    y = camera_height - np.linspace(0.0, COLUMN_TOP, COLUMN_SAMPLES)  # camera y points down: ground at +height
    zz = np.broadcast_to(z[:, None, None], (options.rows, options.cols, COLUMN_SAMPLES))
    in_front = zz > 0.1
    safe_z = np.where(in_front, zz, 1.0)
    u = intrinsics[0, 0] * x[None, :, None] / safe_z + intrinsics[0, 2]
    v = intrinsics[1, 1] * y[None, None, :] / safe_z + intrinsics[1, 2]
    col, row = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)  # pixel centres are at integers
    inside = in_front & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    surface = depth[row.clip(0, height - 1), col.clip(0, width - 1)]
    surface = np.where(surface > 0, surface, np.inf)  # no surface (sky, too far): nothing hides the sample
    seen = inside & (zz <= surface + DEPTH_TOLERANCE)
    out = np.full((options.rows, options.cols), OCCLUDED, dtype=np.uint8)
    out[~inside.any(-1)] = OUTSIDE
    out[seen.any(-1)] = VISIBLE
    return out
