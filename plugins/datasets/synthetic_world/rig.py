"""The camera rig: pinhole intrinsics and camera-to-ego transforms of the four cameras.

Ego frame as KITTI-360's IMU: x forward, y left, z up, origin on the ground under the rig.
Camera frame: x right, y down, z forward. image_00/01 are the forward stereo pair (01 is 00
shifted right by the baseline, same orientation, so P_rect_01 = K [I | -fx b]); image_02/03
look to the left / right and down, standing for the perspective views KITTI-360 users take
from its fisheyes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .options import RigOptions
from .portable_math import matmul

CAMERA_NAMES = ("image_00", "image_01", "image_02", "image_03")

# Columns: camera x (right), y (down), z (forward) expressed in the ego frame.
_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Rig:
    """Per camera (in CAMERA_NAMES order): intrinsics and camera-to-ego transform."""

    intrinsics: np.ndarray  # [4, 3, 3] float64
    cam_to_ego: np.ndarray  # [4, 4, 4] float64
    height: int
    width: int


def _pinhole(focal_over_width: float, height: int, width: int) -> np.ndarray:
    focal = focal_over_width * width
    # pixel centres at integers: the image spans [-0.5, W - 0.5], its centre is (W - 1) / 2
    return np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def build_rig(options: RigOptions, height: int, width: int) -> Rig:
    """The rig for images of ``height`` x ``width`` pixels."""
    yaw, pitch = math.radians(options.side_yaw_deg), math.radians(options.side_pitch_deg)
    rotations = [
        _FORWARD,
        _FORWARD,
        matmul(matmul(_rot_z(yaw), _FORWARD), _rot_x(-pitch)),  # x-rotation by -pitch turns the view down
        matmul(matmul(_rot_z(-yaw), _FORWARD), _rot_x(-pitch)),
    ]
    half = options.baseline / 2.0
    positions = [
        (options.forward_offset, half, options.height),
        (options.forward_offset, -half, options.height),
        (options.forward_offset - 0.4, options.side_lateral_offset, options.height + 0.05),
        (options.forward_offset - 0.4, -options.side_lateral_offset, options.height + 0.05),
    ]
    cam_to_ego = np.tile(np.eye(4), (4, 1, 1))
    for i, (rotation, position) in enumerate(zip(rotations, positions, strict=True)):
        cam_to_ego[i, :3, :3] = rotation
        cam_to_ego[i, :3, 3] = position
    intrinsics = np.stack([_pinhole(options.focal_over_width, height, width)] * 2
                          + [_pinhole(options.side_focal_over_width, height, width)] * 2)
    return Rig(intrinsics=intrinsics, cam_to_ego=cam_to_ego, height=height, width=width)
