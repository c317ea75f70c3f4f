"""Resample a KITTI-360 fisheye (MEI model) into a virtual pinhole view, as BehindTheScenes does.

For each pixel of the virtual view: back-project with its pinhole K, rotate into the fisheye
frame (``fisheye_dir = R @ virtual_dir``), normalise onto the unit sphere, shift by the mirror
parameter (``x / (z + xi)``), apply radial distortion ``1 + k1 r^2 + k2 r^4`` and the
projection ``gamma1, gamma2, u0, v0``. Tangential p1, p2 are not applied (as in BTS).
The maps are computed once per camera and applied with cv2.remap (pixel centres at integers,
the project's convention); pixels outside the fisheye image are black.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .formats import MeiCalibration


def virtual_view_rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """``[3, 3]`` virtual-view-to-fisheye rotation ``Ry(yaw) @ Rx(pitch)`` (camera x right, y down)."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    ry = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
    rx = np.array([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)], [0, math.sin(pitch), math.cos(pitch)]])
    return ry @ rx


def mei_project(directions: np.ndarray, mei: MeiCalibration) -> np.ndarray:
    """Fisheye-frame directions ``[..., 3]`` -> pixels ``[..., 2]`` (NaN where not imaged)."""
    unit = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    denominator = unit[..., 2] + mei.xi
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(denominator > 1e-9, unit[..., 0] / denominator, np.nan)
        y = np.where(denominator > 1e-9, unit[..., 1] / denominator, np.nan)
    r2 = x * x + y * y
    factor = 1 + mei.k1 * r2 + mei.k2 * r2 * r2
    return np.stack([mei.gamma1 * x * factor + mei.u0, mei.gamma2 * y * factor + mei.v0], axis=-1)


def virtual_pinhole_maps(
    mei: MeiCalibration, intrinsics: np.ndarray, size: tuple[int, int], rotation: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps ``([H, W], [H, W])`` float32 giving the fisheye pixel of each view pixel."""
    height, width = size
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    pixels = np.stack([u, v, np.ones_like(u)], axis=-1)  # [H, W, 3]
    directions = pixels @ np.linalg.inv(intrinsics).T @ rotation.T  # [H, W, 3] in the fisheye frame
    uv = np.nan_to_num(mei_project(directions, mei), nan=-1e6)  # NaN -> far outside: black
    return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)


def resample(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Fisheye image ``[h, w, 3]`` -> virtual pinhole view ``[H, W, 3]`` (bilinear)."""
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
