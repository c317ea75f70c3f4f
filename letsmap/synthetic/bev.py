"""BEV semantic truth in the frame of image_00: ground classes under objects' footprints.

Cell (r, c) is the vertical column through x = x_min + (c + 0.5) res, z = z_max - (r + 0.5) res
of the (level) image_00 frame; its class is the object standing there (boxes and cylinders
by footprint), else the ground's class. No visibility mask, as in the paper's labels.
"""

from __future__ import annotations

import numpy as np

from letsmap.synthetic.classes import (
    BEV_ROAD,
    BEV_SIDEWALK,
    BEV_TERRAIN,
    VOID,
    fv_to_bev_lookup,
)
from letsmap.synthetic.options import BevOptions
from letsmap.synthetic.town import (
    BOX,
    GROUND_MARKING,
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


def cell_centres(cam_to_world: np.ndarray, options: BevOptions) -> tuple[np.ndarray, np.ndarray]:
    """World x, y ``[rows, cols]`` (float64) of the BEV cell centres of a level camera."""
    x = options.x_min + (np.arange(options.cols) + 0.5) * options.resolution  # [cols] lateral
    z = options.z_max - (np.arange(options.rows) + 0.5) * options.resolution  # [rows] forward
    rotation, origin = cam_to_world[:3, :3], cam_to_world[:3, 3]
    world_x = origin[0] + rotation[0, 0] * x[None, :] + rotation[0, 2] * z[:, None]
    world_y = origin[1] + rotation[1, 0] * x[None, :] + rotation[1, 2] * z[:, None]
    return world_x, world_y


def bev_truth(town: Town, prims: Primitives, candidates: np.ndarray, cam_to_world: np.ndarray,
              options: BevOptions) -> np.ndarray:
    """BEV classes uint8 ``[rows, cols]`` (KITTI-360-BEV ids, 255 void) around ``cam_to_world``."""
    world_x, world_y = cell_centres(cam_to_world, options)
    bev = _GROUND_TO_BEV[town.ground_class(world_x, world_y)]
    rotation, origin = cam_to_world[:3, :3], cam_to_world[:3, 3]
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
        dx = world_x[rows, cols] - sub.center[k, 0]
        dy = world_y[rows, cols] - sub.center[k, 1]
        if sub.kind[k] == BOX:
            c, s = np.cos(sub.yaw[k]), np.sin(sub.yaw[k])
            inside = (np.abs(c * dx + s * dy) <= sub.half[k, 0]) & (np.abs(-s * dx + c * dy) <= sub.half[k, 1])
        else:
            inside = dx * dx + dy * dy <= sub.half[k, 0] ** 2
        bev[rows, cols][inside] = _FV_TO_BEV[sub.fv_class[k]]
    return bev
