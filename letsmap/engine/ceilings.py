"""Ceilings: what perfect inputs through a lifting path would score, beside the model and the priors.

Where a batch carries camera 0's true FV classes (as BEV classes, 255 where none) and its true depth,
two class maps are scored on the same cells as the model:

- "ceiling: true FV classes lifted with true depth": every pixel, at s x s points inside it (s up to
  16, fewer on large images: ``subsamples_for``), is lifted to 3D with its true depth; each BEV cell
  takes the majority class of the points within the grid's height range that fall in it (none: no
  prediction, a miss). What any monocular lifter of this image could reach.
- "ceiling: this model's lifting, true classes and true density": the true classes one-hot, average
  pooled to the lifted feature stride, lifted into the model's voxel grid like the uniform lifting,
  weighted by the true density (1 in the voxels that hold some of the true surface, from the same
  lifted points), collapsed along height, resized to the labels' cells as the evaluation resizes the
  head's logits (bilinear), argmax per cell. What the configured image size, feature stride and
  voxel grid can carry.

The BEV raster is taken to span the grid's x-z footprint (as the BEV loss does).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from letsmap.geometry.voxels import VoxelGridSpec, collapse_bev, lift_feature_image
from letsmap.palette import BEV_CLASSES, IGNORE_INDEX
from letsmap.parts import VoxelFeatures

CEILING_PREFIX = "ceiling: "
GEOMETRIC_CEILING = "ceiling: true FV classes lifted with true depth"
LIFTING_CEILING = "ceiling: this model's lifting, true classes and true density"
CEILINGS = (GEOMETRIC_CEILING, LIFTING_CEILING)


@dataclass(frozen=True)
class SurfacePoints:
    """Camera 0's true surface as 3D points with classes, ``[B, N]`` each (N = H * W * s * s)."""

    xyz: Tensor  # [B, N, 3] camera frame
    classes: Tensor  # [B, N] int64 BEV classes, IGNORE_INDEX where none
    valid: Tensor  # [B, N] bool: a surface (depth > 0)


def surface_points(classes: Tensor, depth: Tensor, intrinsics: Tensor, subsamples: int) -> SurfacePoints:
    """Lift classes ``[B, H, W]`` with depth ``[B, H, W]`` (0 = none) at s x s points per pixel.

    A sub-pixel point takes its pixel's class; its inverse depth is interpolated (bilinear: exact on a
    plane) where the pixel and its 4 neighbours have depth and the inverse depth is locally affine (second
    differences within 5 % of it), else its depth is the pixel's own (no points between a car and the
    road behind it).
    """
    batch, height, width = classes.shape
    s = subsamples
    d = depth.float()[:, None]  # [B, 1, H, W]
    inverse = torch.where(d > 0, 1.0 / d.clamp(min=1e-6), torch.zeros_like(d))
    padded = F.pad(inverse, (1, 1, 1, 1), mode="replicate")
    centre = padded[..., 1:-1, 1:-1]
    curvature = (padded[..., :-2, 1:-1] + padded[..., 2:, 1:-1] - 2 * centre).abs() + (
        padded[..., 1:-1, :-2] + padded[..., 1:-1, 2:] - 2 * centre
    ).abs()
    surfaced = -F.max_pool2d(-F.pad(d, (1, 1, 1, 1), mode="replicate"), 3, 1, 0) > 0
    smooth = surfaced & (curvature <= 0.05 * centre)  # [B, 1, H, W]
    v = (torch.arange(height * s, device=d.device, dtype=torch.float32) + 0.5) / s - 0.5  # pixel centres at integers
    u = (torch.arange(width * s, device=d.device, dtype=torch.float32) + 0.5) / s - 0.5
    vv, uu = torch.meshgrid(v, u, indexing="ij")  # [Hs, Ws]
    normalised = torch.stack([2 * uu / max(width - 1, 1) - 1, 2 * vv / max(height - 1, 1) - 1], -1)
    bilinear = F.grid_sample(inverse, normalised.expand(batch, -1, -1, -1), mode="bilinear", padding_mode="border",
                             align_corners=True)  # [B, 1, Hs, Ws]

    def up(x: Tensor) -> Tensor:
        return x.repeat_interleave(s, -2).repeat_interleave(s, -1)

    z = torch.where(up(smooth), 1.0 / bilinear.clamp(min=1e-6), up(d))[:, 0]  # [B, Hs, Ws]
    k = intrinsics.float()
    x = (uu - k[:, 0, 2, None, None]) / k[:, 0, 0, None, None] * z
    y = (vv - k[:, 1, 2, None, None]) / k[:, 1, 1, None, None] * z
    return SurfacePoints(
        xyz=torch.stack([x, y, z], -1).reshape(batch, -1, 3),
        classes=up(classes.long()).reshape(batch, -1),
        valid=(up(d)[:, 0] > 0).reshape(batch, -1),
    )


def lifted_with_true_depth(
    points: SurfacePoints, grid: VoxelGridSpec, label_shape: tuple[int, int], num_classes: int = len(BEV_CLASSES)
) -> Tensor:
    """Per-cell majority ``[B, R, C]`` of the classes of the surface points within the grid."""
    batch = points.classes.shape[0]
    rows, cols = label_shape
    x, y, z = points.xyz.unbind(-1)
    cls = points.classes
    keep = points.valid & (cls >= 0) & (cls < num_classes) & _in_grid(points.xyz, grid)
    row = ((grid.z_max - z) / (grid.z_max - grid.z_min) * rows).long().clamp(0, rows - 1)  # row 0 farthest
    col = ((x - grid.x_min) / (grid.x_max - grid.x_min) * cols).long().clamp(0, cols - 1)
    image = torch.arange(batch, device=cls.device)[:, None].expand_as(cls)
    index = ((image * rows + row) * cols + col) * num_classes + cls.clamp(0, num_classes - 1)
    votes = torch.bincount(index[keep], minlength=batch * rows * cols * num_classes)
    return _majority(votes.view(batch, rows, cols, num_classes).permute(0, 3, 1, 2))


def true_density(points: SurfacePoints, grid: VoxelGridSpec) -> Tensor:
    """``[B, 1, Y, Z, X]``: 1 in the voxels that hold some of camera 0's true surface, else 0."""
    batch = points.classes.shape[0]
    keep = points.valid & _in_grid(points.xyz, grid)
    origin = torch.tensor([grid.x_min, grid.y_min, grid.z_min], device=points.xyz.device)
    ix, iy, iz = ((points.xyz - origin) / grid.voxel_size).long().unbind(-1)
    ix, iy, iz = ix.clamp(0, grid.nx - 1), iy.clamp(0, grid.ny - 1), iz.clamp(0, grid.nz - 1)
    image = torch.arange(batch, device=ix.device)[:, None].expand_as(ix)
    index = ((image * grid.ny + iy) * grid.nz + iz) * grid.nx + ix  # the [B, Y, Z, X] layout
    counts = torch.bincount(index[keep], minlength=batch * grid.ny * grid.nz * grid.nx)
    return (counts > 0).float().reshape(batch, 1, *grid.shape)


def true_class_features(classes: Tensor, stride: int, num_classes: int = len(BEV_CLASSES)) -> Tensor:
    """True classes ``[B, H, W]`` one-hot (zero where none), average pooled to feature ``stride``: ``[B, K, h, w]``."""
    valid = (classes >= 0) & (classes < num_classes)
    one_hot = F.one_hot(torch.where(valid, classes.long(), 0), num_classes).permute(0, 3, 1, 2).float()
    one_hot = one_hot * valid[:, None]  # [B, K, H, W]
    return F.avg_pool2d(one_hot, stride) if stride > 1 else one_hot


def true_class_voxels(
    classes: Tensor, points: SurfacePoints, intrinsics: Tensor, grid: VoxelGridSpec, stride: int,
    num_classes: int = len(BEV_CLASSES),
) -> VoxelFeatures:
    """``true_class_features`` lifted like the uniform lifting, times the true density: features
    ``[B, K, Y, Z, X]`` with their valid mask and that density (the perfect input of a BEV head on this path)."""
    pooled = true_class_features(classes, stride, num_classes)
    image_size = (classes.shape[-2], classes.shape[-1])
    lifted, voxel_valid, _ = lift_feature_image(pooled, None, intrinsics.float(), image_size, grid)
    density = true_density(points, grid)
    return VoxelFeatures(features=lifted * density, valid=voxel_valid, density=density)


def lifted_through_grid(
    classes: Tensor, points: SurfacePoints, intrinsics: Tensor, grid: VoxelGridSpec, stride: int,
    label_shape: tuple[int, int], num_classes: int = len(BEV_CLASSES),
) -> Tensor:
    """Class maps ``[B, R, C]`` of true classes ``[B, H, W]`` through the grid at feature ``stride``."""
    voxels = true_class_voxels(classes, points, intrinsics, grid, stride, num_classes)
    mass = collapse_bev(voxels.features, voxels.valid)  # [B, K, Z, X]
    # to the labels' cells as the evaluation resizes the head's logits (bilinear), then argmax
    return _majority(F.interpolate(mass, size=label_shape, mode="bilinear", align_corners=False))


def _in_grid(xyz: Tensor, grid: VoxelGridSpec) -> Tensor:
    x, y, z = xyz.unbind(-1)
    return ((x >= grid.x_min) & (x < grid.x_max) & (y >= grid.y_min) & (y < grid.y_max)
            & (z >= grid.z_min) & (z < grid.z_max))


def _majority(mass: Tensor) -> Tensor:
    """argmax over classes of ``[B, K, R, C]``; IGNORE_INDEX (no prediction) where every class has 0."""
    best = mass.argmax(1)
    return torch.where(mass.sum(1) > 0, best, torch.full_like(best, IGNORE_INDEX))


def subsamples_for(height: int, width: int, points: int = 2**21) -> int:
    """Sub-pixel samples per image axis: about ``points`` lifted points per image, 1 to 16 per axis."""
    return max(1, min(16, int((points / (height * width)) ** 0.5)))


def ceiling_predictions(
    classes: Tensor, depth: Tensor, intrinsics: Tensor, grid: VoxelGridSpec, stride: int, label_shape: tuple[int, int]
) -> dict[str, Tensor]:
    """Both ceilings' class maps ``[B, R, C]`` for camera 0's true classes and depth ``[B, H, W]``."""
    points = surface_points(classes, depth, intrinsics, subsamples_for(*classes.shape[-2:]))
    return {
        GEOMETRIC_CEILING: lifted_with_true_depth(points, grid, label_shape),
        LIFTING_CEILING: lifted_through_grid(classes, points, intrinsics, grid, stride, label_shape),
    }
