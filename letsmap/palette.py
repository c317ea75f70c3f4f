"""The 8 KITTI-360-BEV classes: names, the paper's table headers and the colours pictures use."""

from __future__ import annotations

import numpy as np

IGNORE_INDEX = 255

BEV_CLASSES: tuple[str, ...] = ("road", "sidewalk", "building", "terrain", "person", "two-wheeler", "car", "truck")
# Column headers as in the paper's tables (Tab. 1-5).
BEV_TABLE_HEADERS: tuple[str, ...] = ("Road", "Side.", "Build.", "Terrain", "Person", "2-Wh.", "Car", "Truck")

# RGB colours of the KITTI-360 (Cityscapes) palette for the classes above; void is black.
BEV_PALETTE = np.array(
    [
        (128, 64, 128),  # road
        (244, 35, 232),  # sidewalk
        (70, 70, 70),  # building
        (152, 251, 152),  # terrain
        (220, 20, 60),  # person
        (119, 11, 32),  # two-wheeler
        (0, 0, 142),  # car
        (0, 0, 70),  # truck
    ],
    dtype=np.uint8,
)
VOID_COLOUR = np.array((0, 0, 0), dtype=np.uint8)


def colourise_bev(classes: np.ndarray) -> np.ndarray:
    """Class map ``[R, C]`` (255 or any out-of-range value = void) -> RGB ``[R, C, 3]`` uint8."""
    rgb = np.empty((*classes.shape, 3), dtype=np.uint8)
    rgb[:] = VOID_COLOUR
    known = (classes >= 0) & (classes < len(BEV_PALETTE))
    rgb[known] = BEV_PALETTE[classes[known]]
    return rgb
