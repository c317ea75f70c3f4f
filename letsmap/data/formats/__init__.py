"""File formats every dataset and the deploy commands share: camera images, index masks and KITTI depth
PNGs (``images``), video files (``video``), header sizes (``image_header``), plausibility checks of numbers
read from files (``plausible``) and the two errors a user acts on (``errors``). The core imports these
modules themselves; plugins get them through ``letsmap.api``, the one place they are re-exported.

The layouts of particular datasets (KITTI-360, KITTI-360-BEV, KITTI odometry, nuScenes) live beside their
plugins, in ``letsmap.builtins.datasets.formats``.
"""
