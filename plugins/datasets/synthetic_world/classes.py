"""Semantic classes of the synthetic world: KITTI-360 FV train ids and their BEV class.

The FV ids are KITTI-360's (Cityscapes) 19 train ids; the BEV ids are the 8 KITTI-360-BEV
classes (REFERENCE.md section 2), 255 = void.
"""

from __future__ import annotations

import numpy as np

VOID = 255

# KITTI-360 / Cityscapes train ids of the FV classes the world contains.
ROAD, SIDEWALK, BUILDING, WALL, FENCE, POLE = 0, 1, 2, 3, 4, 5
VEGETATION, TERRAIN, SKY, PERSON, RIDER, CAR, TRUCK, BUS = 8, 9, 10, 11, 12, 13, 14, 15
MOTORCYCLE, BICYCLE = 17, 18

# BEV classes (KITTI-360-BEV).
BEV_ROAD, BEV_SIDEWALK, BEV_BUILDING, BEV_TERRAIN = 0, 1, 2, 3
BEV_PERSON, BEV_TWO_WHEELER, BEV_CAR, BEV_TRUCK = 4, 5, 6, 7

_FV_TO_BEV = {
    ROAD: BEV_ROAD, SIDEWALK: BEV_SIDEWALK, BUILDING: BEV_BUILDING, WALL: BEV_BUILDING,
    FENCE: BEV_BUILDING, TERRAIN: BEV_TERRAIN, PERSON: BEV_PERSON, RIDER: BEV_TWO_WHEELER,
    MOTORCYCLE: BEV_TWO_WHEELER, BICYCLE: BEV_TWO_WHEELER, CAR: BEV_CAR, TRUCK: BEV_TRUCK, BUS: BEV_TRUCK,
}


def fv_to_bev_lookup() -> np.ndarray:
    """``lookup[fv_id] = bev_id`` for every uint8 value (classes without a BEV class -> 255)."""
    lookup = np.full(256, VOID, dtype=np.uint8)
    for fv, bev in _FV_TO_BEV.items():
        lookup[fv] = bev
    return lookup
