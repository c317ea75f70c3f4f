"""BEV semantic truth in the frame of image_00: ground classes under objects' footprints.

Cell (r, c) is the vertical column through x = x_min + (c + 0.5) res, z = z_max - (r + 0.5) res
of the (level) image_00 frame; its class is the object standing there (boxes and cylinders
by footprint), else the ground's class. No visibility mask, as in the paper's labels.
"""

from __future__ import annotations

import cv2
import numpy as np

from .classes import (
    BEV_ROAD,
    BEV_SIDEWALK,
    BEV_TERRAIN,
    VOID,
    fv_to_bev_lookup,
)
from .options import BevOptions
from .town import (
    BOX,
    GROUND_MARKING,
    GROUND_RESOLUTION,
    GROUND_ROAD,
    GROUND_SIDEWALK,
    GROUND_TERRAIN,
    Primitives,
    Town,
)

_GROUND_TO_BEV = np.zeros(4, dtype=np.uint8)
_GROUND_TO_BEV[[GROUND_TERRAIN, GROUND_ROAD, GROUND_SIDEWALK, GROUND_MARKING]] = (
    BEV_TERRAIN, BEV_ROAD, BEV_SIDEWALK, BEV_ROAD)
_FV_TO_BEV = fv_to_bev_lookup()


def _ground_classes(town: Town, cam_to_world: np.ndarray, options: BevOptions) -> np.ndarray:
    """GROUND_* ``[rows, cols]`` at the cell centres: one nearest-neighbour affine warp of the raster.

    Cell (r, c) lies at world ``o + R[:, 0] x_c + R[:, 2] z_r``, affine in (c, r); OpenCV's
    pixel centres are at integers, so raster cell i (covering [i, i + 1) * res) is at i.
    """
    rotation, origin = cam_to_world[:3, :3], cam_to_world[:3, 3]
    res, inv = options.resolution, 1.0 / GROUND_RESOLUTION
    # world = base + step_c * c + step_r * r  (x and y rows)
    step_c = rotation[:2, 0] * res
    step_r = -rotation[:2, 2] * res
    base = origin[:2] + rotation[:2, 0] * (options.x_min + 0.5 * res) + rotation[:2, 2] * (options.z_max - 0.5 * res)
    raster_origin = np.array(town.origin)
    affine = np.stack([step_c * inv, step_r * inv, (base - raster_origin) * inv - 0.5], -1)  # [2, 3]
    return cv2.warpAffine(town.ground, affine, (options.cols, options.rows),
                          flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=GROUND_TERRAIN)


def bev_truth(town: Town, prims: Primitives, candidates: np.ndarray, cam_to_world: np.ndarray,
              options: BevOptions) -> np.ndarray:
    """BEV classes uint8 ``[rows, cols]`` (KITTI-360-BEV ids, 255 void) around ``cam_to_world``."""
    bev = _GROUND_TO_BEV[_ground_classes(town, cam_to_world, options)]
    rotation, origin = cam_to_world[:3, :3], cam_to_world[:3, 3]
    x = options.x_min + (np.arange(options.cols) + 0.5) * options.resolution  # [cols] lateral
    z = options.z_max - (np.arange(options.rows) + 0.5) * options.resolution  # [rows] forward
    # object footprints: test only the cells of each footprint's bounding rectangle in the grid
    sub = prims.take(candidates)
    radius = sub.footprint_radius()
    rel_x, rel_y = sub.center[:, 0] - origin[0], sub.center[:, 1] - origin[1]
    lateral = rotation[0, 0] * rel_x + rotation[1, 0] * rel_y  # camera x of the centre
    forward = rotation[0, 2] * rel_x + rotation[1, 2] * rel_y  # camera z of the centre
    c0 = np.floor((lateral - radius - options.x_min) / options.resolution).astype(np.int64)
    c1 = np.ceil((lateral + radius - options.x_min) / options.resolution).astype(np.int64) + 1
    r0 = np.floor((options.z_max - forward - radius) / options.resolution).astype(np.int64)
    r1 = np.ceil((options.z_max - forward + radius) / options.resolution).astype(np.int64) + 1
    order = np.argsort(_FV_TO_BEV[sub.fv_class] != VOID, kind="stable")  # void things first, classes on top
    for k in order:
        rows = slice(max(r0[k], 0), min(r1[k], options.rows))
        cols = slice(max(c0[k], 0), min(c1[k], options.cols))
        if rows.start >= rows.stop or cols.start >= cols.stop:
            continue
        # cell centres relative to the primitive's centre (world x, y)
        dx = (origin[0] - sub.center[k, 0]) + rotation[0, 0] * x[None, cols] + rotation[0, 2] * z[rows, None]
        dy = (origin[1] - sub.center[k, 1]) + rotation[1, 0] * x[None, cols] + rotation[1, 2] * z[rows, None]
        if sub.kind[k] == BOX:
            c, s = sub.cos_yaw[k], sub.sin_yaw[k]
            inside = (np.abs(c * dx + s * dy) <= sub.half[k, 0]) & (np.abs(-s * dx + c * dy) <= sub.half[k, 1])
        else:
            inside = dx * dx + dy * dy <= sub.half[k, 0] ** 2
        bev[rows, cols][inside] = _FV_TO_BEV[sub.fv_class[k]]
    return bev
