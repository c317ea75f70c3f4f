"""Readers and writers of the exact on-disk dataset formats; every writer has its reader.

Writers exist so that tests and the synthetic world generator produce trees a real download
would have; each ``write_*`` output reads back exactly with its ``read_*`` (floats are written
with their shortest round-trip repr, images as lossless PNG). Errors: MissingDataError (path +
what it should contain), DataFormatError (path + what is wrong).

KITTI-360 raw root (``kitti360_layout`` gives every path)::

    data_2d_raw/<seq>/image_00|01/data_rect/<%010d>.png   write_rgb / read_rgb
    data_2d_raw/<seq>/image_02|03/data_rgb/<%010d>.png    write_rgb / read_rgb (fisheye)
    data_poses/<seq>/poses.txt                            write_poses / read_poses
    calibration/perspective.txt                           write_perspective / read_perspective
    calibration/calib_cam_to_pose.txt                     write_cam_to_pose / read_cam_to_pose
    calibration/image_02.yaml, image_03.yaml              write_mei_yaml / read_mei_yaml
    (KITTI depth PNGs anywhere)                           write_depth_png / read_depth_png

How our Sample maps onto these files (what the kitti360 plugin computes):
``intrinsics = P_rect[:, :3]``, ``cam_to_ego = T_cam_to_pose @ inv(R_rect)`` (4x4, R_rect
padded), ``ego_poses[t, c] = poses.txt[frame of camera c at t]`` (IMU-to-world). A generator with
pinhole K, camera-to-rig ``cam_to_ego`` and rig-to-world poses therefore writes ``P_rect = [K | 0]``,
``R_rect = I``, ``calib_cam_to_pose[image_0X] = cam_to_ego`` and the poses as they are.
Pinhole views standing for the fisheyes go to image_02/03 with ``pinhole_as_mei(K)`` as their
yaml (xi = 0 makes MEI a pinhole); read them with ``fisheye_rotation_deg = (0, 0)`` and the
same K as image_00, and they come back unchanged (tests/data/test_generator_round_trip.py).

KITTI-360-BEV / PanopticBEV label root (``bev_release``; layout in its docstring)::

    metadata_ortho.bin / metadata_front.bin   write_metadata / read_metadata (LabelMetadata)
    bev_msk/bev_ortho/<id>.png                write_bev_label / read_bev_label
    front_msk_seam/front/<id>.png             write_front_label / read_front_label
    bev_msk/visibility/<id>.png               write_visibility / read_visibility (synthetic world only)

KITTI-360 2D semantics (``kitti360_semantics``): ``data_2d_semantics/train/<seq>/image_00/semantic/``
label-id PNGs (write_semantic_png / read_semantic_png, train ids or SkyEye's 10 FV classes in memory), the
19 train-id classes.
    split/<name>.txt, split/percentages/...   write_split / read_split (+ split_path, ...)
    img/front.json                            write_image_map / read_image_map

``write_bev_label`` takes the in-memory BEV ``[rows, cols]`` (row 0 farthest, columns
left to right = camera +x, 255 void) and returns the image record to put in
``LabelMetadata.images``; ``read_bev_label`` gives that array back. The one conversion between
our layout and the release's rotated storage is ``bev_from_stored`` / ``stored_from_bev``.

KITTI odometry (``kitti_odometry``: paths, ``read_calib`` / ``write_calib`` of
``sequences/<NN>/calib.txt``, ``read_poses`` / ``write_poses`` of ``poses/<NN>.txt``; layout in
its docstring).

nuScenes (``nuscenes_tables``): ``read_table`` / ``write_table`` of ``<root>/<version>/*.json``
indexed by token; ``pose_matrix`` for translation + (w, x, y, z) quaternion records.
"""

from letsmap.api import (
    DataFormatError,
    MissingDataError,
    read_depth_png,
    read_index_png,
    read_rgb,
    write_depth_png,
    write_index_png,
    write_rgb,
)

from .bev_release import (
    BEV_CLASSES,
    OCCLUDED,
    OUTSIDE,
    VISIBLE,
    VOID,
    BevRaster,
    LabelMetadata,
    bev_from_stored,
    bev_mask_path,
    default_meta,
    front_mask_path,
    image_map_path,
    metadata_path,
    percentage_split_path,
    read_bev_label,
    read_front_label,
    read_image_map,
    read_metadata,
    read_split,
    read_visibility,
    split_path,
    stored_from_bev,
    visibility_path,
    write_bev_label,
    write_front_label,
    write_image_map,
    write_metadata,
    write_split,
    write_visibility,
)
from .kitti360_calibration import (
    MeiCalibration,
    RectifiedCamera,
    pinhole_as_mei,
    read_cam_to_pose,
    read_mei_yaml,
    read_perspective,
    write_cam_to_pose,
    write_mei_yaml,
    write_perspective,
)
from .kitti360_poses import read_poses, write_poses
from .kitti360_semantics import (
    SKYEYE_FV_CLASSES,
    TRAIN_CLASSES,
    FvClassSet,
    bev_lookup_of_categories,
    front_meta,
    read_semantic_png,
    semantic_path,
    write_semantic_png,
)
from .nuscenes_tables import pose_matrix, read_table, write_table

__all__ = [
    "OCCLUDED",
    "OUTSIDE",
    "TRAIN_CLASSES",
    "SKYEYE_FV_CLASSES",
    "FvClassSet",
    "VISIBLE",
    "bev_lookup_of_categories",
    "front_meta",
    "read_semantic_png",
    "read_visibility",
    "semantic_path",
    "visibility_path",
    "write_semantic_png",
    "write_visibility",
    "BEV_CLASSES",
    "VOID",
    "BevRaster",
    "DataFormatError",
    "LabelMetadata",
    "MeiCalibration",
    "MissingDataError",
    "RectifiedCamera",
    "bev_from_stored",
    "bev_mask_path",
    "default_meta",
    "front_mask_path",
    "image_map_path",
    "metadata_path",
    "percentage_split_path",
    "pinhole_as_mei",
    "pose_matrix",
    "read_bev_label",
    "read_cam_to_pose",
    "read_depth_png",
    "read_front_label",
    "read_image_map",
    "read_index_png",
    "read_mei_yaml",
    "read_metadata",
    "read_perspective",
    "read_poses",
    "read_rgb",
    "read_split",
    "read_table",
    "split_path",
    "stored_from_bev",
    "write_bev_label",
    "write_cam_to_pose",
    "write_depth_png",
    "write_front_label",
    "write_image_map",
    "write_index_png",
    "write_mei_yaml",
    "write_metadata",
    "write_perspective",
    "write_poses",
    "write_rgb",
    "write_split",
    "write_table",
]
