"""Pinhole cameras: intrinsics that follow resize and crop, batched projection and back-projection.

Camera frame: x right, y down, z forward. Pixel (u, v) has its centre at integer coordinates and
covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]; u is the column, v the row. Depth means the z
coordinate in the camera frame (not the distance along the ray).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


class Projection(NamedTuple):
    """Pixel coordinates and camera-frame depth of projected points."""

    uv: Tensor  # [..., N, 2] (u = column, v = row), pixel centres at integers
    depth: Tensor  # [..., N] z in the camera frame; points with depth <= min_depth are behind


def intrinsics_matrix(fx: Tensor | float, fy: Tensor | float, cx: Tensor | float, cy: Tensor | float) -> Tensor:
    """Pinhole matrices ``[..., 3, 3]`` from focal lengths and principal points (broadcast)."""
    fx, fy, cx, cy = torch.broadcast_tensors(*(torch.as_tensor(v, dtype=torch.float32) for v in (fx, fy, cx, cy)))
    zero, one = torch.zeros_like(fx), torch.ones_like(fx)
    return torch.stack([fx, zero, cx, zero, fy, cy, zero, zero, one], dim=-1).reshape(*fx.shape, 3, 3)


def resize_intrinsics(intrinsics: Tensor, from_size: tuple[int, int], to_size: tuple[int, int]) -> Tensor:
    """Intrinsics ``[..., 3, 3]`` of an image resized from ``(H, W)`` to ``(H', W')``.

    With pixel centres at integers a point at u maps to (u + 0.5) * W'/W - 0.5, so
    fx' = fx * sx and cx' = (cx + 0.5) * sx - 0.5. Use it for feature maps too: a stride-14
    ViT grid of a 448x1344 image is the resize to (32, 96).
    """
    scale_y, scale_x = to_size[0] / from_size[0], to_size[1] / from_size[1]
    scaled = intrinsics.clone()
    scaled[..., 0, :] = intrinsics[..., 0, :] * scale_x
    scaled[..., 1, :] = intrinsics[..., 1, :] * scale_y
    scaled[..., 0, 2] = (intrinsics[..., 0, 2] + 0.5) * scale_x - 0.5
    scaled[..., 1, 2] = (intrinsics[..., 1, 2] + 0.5) * scale_y - 0.5
    return scaled


def crop_intrinsics(intrinsics: Tensor, top: int, left: int) -> Tensor:
    """Intrinsics ``[..., 3, 3]`` of the crop whose first row/column are ``top``/``left``."""
    cropped = intrinsics.clone()
    cropped[..., 0, 2] = intrinsics[..., 0, 2] - left
    cropped[..., 1, 2] = intrinsics[..., 1, 2] - top
    return cropped


def project(points: Tensor, intrinsics: Tensor, min_depth: float = 1e-3) -> Projection:
    """Project camera-frame points ``[..., N, 3]`` with intrinsics ``[..., 3, 3]``.

    Depth is clamped to ``min_depth`` before the division so points behind the camera give
    finite (meaningless) pixels; callers mask them with ``depth > min_depth``.
    """
    depth = points[..., 2]  # [..., N]
    homogeneous = points @ intrinsics.to(points.dtype).transpose(-1, -2)  # [..., N, 3]
    uv = homogeneous[..., :2] / depth.clamp(min=min_depth)[..., None]
    return Projection(uv=uv, depth=depth)


def backproject(uv: Tensor, depth: Tensor, intrinsics: Tensor) -> Tensor:
    """Camera-frame points ``[..., N, 3]`` = depth * K^-1 [u, v, 1] for pixels ``[..., N, 2]``, depth ``[..., N]``."""
    homogeneous = torch.cat([uv, torch.ones_like(uv[..., :1])], dim=-1)  # [..., N, 3]
    inverse = torch.linalg.inv(intrinsics.to(torch.float64)).to(uv.dtype)  # exact even for half inputs
    rays = homogeneous @ inverse.transpose(-1, -2)  # z = 1
    return rays * depth[..., None]


def pixel_grid(
    height: int, width: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Pixel centre coordinates ``[H, W, 2]`` as (u, v): entry [v, u] holds (u, v)."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype), torch.arange(width, device=device, dtype=dtype), indexing="ij"
    )
    return torch.stack([u, v], dim=-1)
