"""Independent numpy check of photometric consistency: warp a source view into a target view.

Everything is read back from the written files (poses.txt, perspective.txt,
calib_cam_to_pose.txt, depth PNGs, images), so this checks the files, not the generator's memory.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from letsmap.builtins.datasets.formats import kitti360_layout as layout
from letsmap.builtins.datasets.formats import read_cam_to_pose, read_depth_png, read_perspective, read_poses, read_rgb


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample ``image`` [H, W, C] at pixel coordinates u, v [N] (centres at integers, inside)."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    u1, v1 = np.minimum(u0 + 1, image.shape[1] - 1), np.minimum(v0 + 1, image.shape[0] - 1)
    wu, wv = (u - u0)[:, None], (v - v0)[:, None]
    top = image[v0, u0] * (1 - wu) + image[v0, u1] * wu
    bottom = image[v1, u0] * (1 - wu) + image[v1, u1] * wu
    return top * (1 - wv) + bottom * wv


def cam_to_world(root: Path, sequence: str, camera: str, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(intrinsics [3, 3], camera-to-world [4, 4]) of a rectified camera, read from the files."""
    rectified = read_perspective(layout.perspective_path(root))[camera]
    rect_to_raw = np.eye(4)
    rect_to_raw[:3, :3] = rectified.rectification.T
    pose = read_poses(layout.poses_path(root, sequence))[frame]
    return rectified.intrinsics, pose @ read_cam_to_pose(layout.cam_to_pose_path(root))[camera] @ rect_to_raw


def warp_error(root: Path, sequence: str, target: tuple[str, int], source: tuple[str, int],
               tolerance: float = 0.02) -> tuple[float, float]:
    """(mean |I_target - warped I_source| in [0, 1] over non-occluded pixels, fraction of such pixels).

    A target pixel counts when its written depth is valid, it projects inside the source image
    among valid source depths, and the source's written depth there (bilinear) agrees with the
    projected depth within ``tolerance`` (relative), i.e. it is not occluded in the source view.
    """
    k_t, pose_t = cam_to_world(root, sequence, *target)
    k_s, pose_s = cam_to_world(root, sequence, *source)
    image_t = read_rgb(layout.image_path(root, sequence, target[0], target[1], rectified=True)) / 255.0
    image_s = read_rgb(layout.image_path(root, sequence, source[0], source[1], rectified=True)) / 255.0
    depth_t = read_depth_png(layout.depth_path(root, sequence, *target)).astype(np.float64)
    depth_s = read_depth_png(layout.depth_path(root, sequence, *source)).astype(np.float64)
    height, width = depth_t.shape
    v, u = np.mgrid[0:height, 0:width]
    valid = depth_t > 0
    u, v, d = u[valid].astype(np.float64), v[valid].astype(np.float64), depth_t[valid]
    points = np.stack([(u - k_t[0, 2]) / k_t[0, 0] * d, (v - k_t[1, 2]) / k_t[1, 1] * d, d, np.ones_like(d)])
    relative = np.linalg.inv(pose_s) @ pose_t  # target camera -> source camera, float64
    x, y, z, _ = relative @ points
    z_safe = np.maximum(z, 1e-6)
    us, vs = k_s[0, 0] * x / z_safe + k_s[0, 2], k_s[1, 1] * y / z_safe + k_s[1, 2]
    inside = (z > 0.1) & (us >= 0) & (us <= width - 1) & (vs >= 0) & (vs <= height - 1)
    us, vs, z = us[inside], vs[inside], z[inside]
    source_depth = _bilinear(depth_s[..., None], us, vs)[:, 0]
    corners_valid = _bilinear((depth_s > 0).astype(np.float64)[..., None], us, vs)[:, 0] > 0.999
    visible = corners_valid & (np.abs(source_depth - z) <= tolerance * z)
    warped = _bilinear(image_s, us[visible], vs[visible])
    target_colour = image_t[v[inside][visible].astype(int), u[inside][visible].astype(int)]
    return float(np.abs(warped - target_colour).mean()), float(visible.sum() / valid.size)
