"""File formats every dataset and the deploy commands share: camera images, index masks and KITTI depth
PNGs (``images``), video files (``video``), header sizes (``image_header``), plausibility checks of numbers
read from files (``plausible``) and the two errors a user acts on (``errors``).

The layouts of particular datasets (KITTI-360, KITTI-360-BEV, KITTI odometry, nuScenes) live beside their
plugins, in ``letsmap.builtins.datasets.formats``.
"""

from letsmap.data.formats.errors import DataFormatError, MissingDataError
from letsmap.data.formats.images import (
    read_depth_png,
    read_index_png,
    read_rgb,
    write_depth_png,
    write_index_png,
    write_rgb,
)

__all__ = [
    "DataFormatError",
    "MissingDataError",
    "read_depth_png",
    "read_index_png",
    "read_rgb",
    "write_depth_png",
    "write_index_png",
    "write_rgb",
]
