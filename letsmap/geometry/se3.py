"""Rigid transforms (SE(3)) as 4x4 matrices with any leading batch dims.

Poses are X-to-world (camera-to-world, ego-to-world). Pose algebra that chains or inverts
poses from a dataset runs in float64: world coordinates are large (kilometres) and float32
loses centimetres there.
"""

from __future__ import annotations

import torch
from torch import Tensor


def make_pose(rotation: Tensor, translation: Tensor) -> Tensor:
    """4x4 transforms ``[..., 4, 4]`` from rotations ``[..., 3, 3]`` and translations ``[..., 3]``."""
    batch = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    dtype = torch.promote_types(rotation.dtype, translation.dtype)
    top = torch.cat(
        [rotation.to(dtype).expand(*batch, 3, 3), translation.to(dtype).expand(*batch, 3)[..., None]], dim=-1
    )  # [..., 3, 4]
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device=rotation.device).expand(*batch, 1, 4)
    return torch.cat([top, bottom], dim=-2)


def axis_angle_to_rotation(axis_angle: Tensor) -> Tensor:
    """Rotation matrices ``[..., 3, 3]`` from axis-angle vectors ``[..., 3]`` (Rodrigues' formula)."""
    theta = axis_angle.norm(dim=-1)[..., None, None]  # [..., 1, 1]
    x, y, z = axis_angle.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*x.shape, 3, 3)
    small = theta < 1e-6
    safe = torch.where(small, torch.ones_like(theta), theta)
    # sin(t)/t and (1-cos(t))/t^2 with their Taylor series near zero, so gradients stay finite
    a = torch.where(small, 1 - theta**2 / 6, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta**2 / 24, (1 - torch.cos(safe)) / safe**2)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * skew + b * (skew @ skew)


def invert_pose(pose: Tensor) -> Tensor:
    """Inverse of rigid transforms ``[..., 4, 4]`` (closed form: R^T, -R^T t), same dtype."""
    rotation_t = pose[..., :3, :3].transpose(-1, -2)
    return make_pose(rotation_t, -(rotation_t @ pose[..., :3, 3:])[..., 0])


def compose_poses(*poses: Tensor) -> Tensor:
    """Product ``poses[0] @ poses[1] @ ...`` in float64 (broadcast over leading dims)."""
    result = poses[0].to(torch.float64)
    for pose in poses[1:]:
        result = result @ pose.to(torch.float64)
    return result


def relative_pose(pose_a: Tensor, pose_b: Tensor) -> Tensor:
    """Transform ``[..., 4, 4]`` (float64) mapping points of frame a into frame b.

    ``pose_a`` and ``pose_b`` are a-to-world and b-to-world; the result is inv(pose_b) @ pose_a.
    """
    return invert_pose(pose_b.to(torch.float64)) @ pose_a.to(torch.float64)


def transform_points(transform: Tensor, points: Tensor) -> Tensor:
    """Apply transforms ``[..., 4, 4]`` to points ``[..., N, 3]`` -> ``[..., N, 3]``.

    The transform is cast to the points' dtype (compute relative poses in float64 first, then
    apply them to float32 points near the origin).
    """
    transform = transform.to(points.dtype)
    rotation = transform[..., :3, :3]  # [..., 3, 3]
    translation = transform[..., None, :3, 3]  # [..., 1, 3]
    return points @ rotation.transpose(-1, -2) + translation
