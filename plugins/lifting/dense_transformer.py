"""PanopticBEV's dense transformer (Gosala and Valada, RA-L 2022) as a lifting: FV features -> BEV features.

A learnt two-way softmax mask splits the FV features into a vertical and a flat part, each taken to BEV by its
own pathway, and both are merged by convs in BEV:

- vertical (things that stand up): per image column, a depth attention over ``depth_bins`` polar depth bins;
  the features expanded into a volumetric lattice (depth bins x channels x rows x columns) by a 3D conv, weighted
  by the attention, flattened over the image rows by a 3D conv, and warped from the polar (depth bin, column)
  layout to the orthographic grid with the intrinsics (a grid column at lateral x and depth z is image column
  fx x / z + cx, whatever its height, since the grid is axis-aligned in the camera frame);
- flat (the ground): inverse perspective mapping, the ground plane ``camera_height`` below the camera, which looks
  down by ``camera_pitch``: a BEV cell's ground point is a homography of its (x, z) from intrinsics and extrinsics.
  Where a learnt confidence says IPM is wrong, the FV features there (and those IPM never maps: above the horizon,
  outside the grid) go through an error-correction module (image rows -> depth bins per column, polar warp),
  added to the IPM features and refined by a residual conv block.

The lifting contract returns voxels ``[B, F, Y, Z, X]``: the merged BEV map ``[B, F, Z, X]`` is broadcast over the
grid's height cells, every voxel valid, so the BEV head's height collapse (mean or learned) gives the merged map
itself. The geometric pathway's density is not read (PanopticBEV is supervised only); it takes any backbone and
adapter. Deviations from PanopticBEV's code are listed in ``docs/baselines_pobev.md``.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.api import (
    FeatureMap,
    Lifting,
    LiftingBuilder,
    PluginSpec,
    VoxelFeatures,
    VoxelGridSpec,
    hookimpl,
    resize_intrinsics,
    sample_pixels,
    spec,
)


class DenseTransformerConfig(BaseModel):
    """Widths of PanopticBEV's KITTI-360 config (tfm_channels 128, BEV 256); the camera of KITTI-360's image_00."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["dense_transformer"] = "dense_transformer"
    channels: int = Field(128, ge=2)  # the transformer's width (tfm_channels); the vertical lattice has half
    out_channels: int = Field(256, ge=1)  # the merged BEV features (bev_ms_channels)
    depth_bins: int = Field(88, ge=2)  # polar depth bins over the grid's forward range (SkyEye's grid: 88 slices)
    rows: int = Field(56, ge=1)  # image rows the row-indexed convs take (448 px at stride 8); maps are resized to it
    camera_height: float = Field(1.55, gt=0)  # metres above the ground plane (KITTI-360 image_00, PanopticBEV's 1.55)
    camera_pitch: float = Field(5.64, gt=-45, lt=45)  # degrees the camera looks down (KITTI-360 image_00 to its IMU)


# --- geometry of the two warps ---------------------------------------------------------------------------------


def ground_homography(intrinsics: Tensor, camera_height: float, pitch_deg: float) -> Tensor:
    """``[B, 3, 3]`` mapping a ground point's camera-frame (x, z, 1) to its homogeneous pixel (u w, v w, w), w = z.

    The ground plane is ``d . p = camera_height`` with d = (0, cos p, sin p) the world's down direction in the
    camera frame (x right, y down, z forward) of a camera pitched down by p; its point above (x, z) has
    y = (h - z sin p) / cos p, so [x, y, z] = G [x, z, 1] and the homography is K G (intrinsics + extrinsics).
    """
    pitch = math.radians(pitch_deg)
    ground = intrinsics.new_tensor(
        [[1.0, 0.0, 0.0], [0.0, -math.tan(pitch), camera_height / math.cos(pitch)], [0.0, 1.0, 0.0]]
    )
    return intrinsics @ ground


def bev_cell_centres(grid: VoxelGridSpec, device: torch.device, dtype: torch.dtype) -> Tensor:
    """The grid's BEV cell centres ``[Z, X, 2]`` as (x, z), in the grid's layout (row k = k-th nearest slice)."""
    x = grid.x_min + (torch.arange(grid.nx, device=device, dtype=dtype) + 0.5) * grid.voxel_size
    z = grid.z_min + (torch.arange(grid.nz, device=device, dtype=dtype) + 0.5) * grid.voxel_size
    zz, xx = torch.meshgrid(z, x, indexing="ij")
    return torch.stack([xx, zz], dim=-1)


def ground_pixels(xz: Tensor, intrinsics: Tensor, camera_height: float, pitch_deg: float) -> tuple[Tensor, Tensor]:
    """Pixels ``[B, N, 2]`` of the ground points below ``xz [N, 2]`` (camera-frame x, z), and whether each lies in
    front of the camera ``[B, N]`` (its depth is positive)."""
    homography = ground_homography(intrinsics, camera_height, pitch_deg)  # [B, 3, 3]
    points = torch.cat([xz, torch.ones_like(xz[:, :1])], dim=-1)  # [N, 3]
    image = points @ homography.transpose(-1, -2)  # [B, N, 3]
    depth = image[..., 2]
    return image[..., :2] / depth.clamp(min=1e-6)[..., None], depth > 1e-6


def pixel_ground(uv: Tensor, intrinsics: Tensor, camera_height: float, pitch_deg: float) -> tuple[Tensor, Tensor]:
    """The inverse of ``ground_pixels``: camera-frame (x, z) ``[B, N, 2]`` of the ground each pixel ``uv [B, N, 2]``
    sees, and whether its ray meets the ground in front of the camera ``[B, N]`` (false above the horizon)."""
    pitch = math.radians(pitch_deg)
    fx, fy = intrinsics[:, None, 0, 0], intrinsics[:, None, 1, 1]
    cx, cy = intrinsics[:, None, 0, 2], intrinsics[:, None, 1, 2]
    ray_x, ray_y = (uv[..., 0] - cx) / fx, (uv[..., 1] - cy) / fy  # rays with z = 1
    towards_ground = ray_y * math.cos(pitch) + math.sin(pitch)  # d . ray
    hits = towards_ground > 1e-6
    scale = camera_height / towards_ground.clamp(min=1e-6)  # the ray's depth where it meets the ground
    return torch.stack([ray_x * scale, scale], dim=-1), hits


def grid_cells(xz: Tensor, grid: VoxelGridSpec) -> Tensor:
    """BEV positions (x, z) ``[..., 2]`` as (column, row) coordinates of the grid's layout, cell centres at integers."""
    column = (xz[..., 0] - grid.x_min) / grid.voxel_size - 0.5
    row = (xz[..., 1] - grid.z_min) / grid.voxel_size - 0.5
    return torch.stack([column, row], dim=-1)


def inverse_perspective_map(
    features: Tensor, intrinsics: Tensor, grid: VoxelGridSpec, camera_height: float, pitch_deg: float
) -> tuple[Tensor, Tensor]:
    """IPM: the feature ``[B, C, h, w]`` (intrinsics of the map) at each BEV cell's ground point -> ``[B, C, Z, X]``,
    zero where that point is behind the camera or outside the image; and that validity ``[B, 1, Z, X]``."""
    centres = bev_cell_centres(grid, features.device, torch.float32).reshape(-1, 2)  # [ZX, 2]
    uv, in_front = ground_pixels(centres, intrinsics.float(), camera_height, pitch_deg)  # [B, ZX, 2]
    sampled = sample_pixels(features, uv)  # values [B, C, ZX], valid [B, 1, ZX]
    valid = sampled.valid & in_front[:, None]
    shape = (features.shape[0], -1, grid.nz, grid.nx)
    return (sampled.values * valid).reshape(shape), valid.reshape(shape)


def ground_to_image(bev: Tensor, intrinsics: Tensor, image_size: tuple[int, int], grid: VoxelGridSpec,
                    camera_height: float, pitch_deg: float) -> tuple[Tensor, Tensor]:
    """The BEV map ``[B, C, Z, X]`` seen back in the image ``(h, w)``: each pixel takes the cell of the ground it
    sees -> ``[B, C, h, w]``, and whether that ground lies in front and inside the grid ``[B, 1, h, w]``."""
    height, width = image_size
    v, u = torch.meshgrid(torch.arange(height, device=bev.device, dtype=torch.float32),
                          torch.arange(width, device=bev.device, dtype=torch.float32), indexing="ij")
    uv = torch.stack([u, v], dim=-1).reshape(1, -1, 2).expand(bev.shape[0], -1, -1)  # [B, hw, 2]
    xz, hits = pixel_ground(uv, intrinsics.float(), camera_height, pitch_deg)
    sampled = sample_pixels(bev, grid_cells(xz, grid))  # values [B, C, hw]
    covered = sampled.valid & hits[:, None]
    shape = (bev.shape[0], -1, height, width)
    return (sampled.values * covered).reshape(shape), covered.reshape(shape)


def polar_to_grid(polar: Tensor, intrinsics: Tensor, grid: VoxelGridSpec) -> Tensor:
    """Perspective to orthographic: ``polar [B, C, D, w]`` (D depth bins spanning the grid's forward range, image
    columns of a map with ``intrinsics``) sampled at each BEV cell's column and depth -> ``[B, C, Z, X]``."""
    centres = bev_cell_centres(grid, polar.device, torch.float32).reshape(-1, 2)  # [ZX, 2]
    fx, cx = intrinsics[:, None, 0, 0].float(), intrinsics[:, None, 0, 2].float()
    column = fx * centres[:, 0] / centres[:, 1].clamp(min=1e-6) + cx  # [B, ZX]
    bins = polar.shape[2]
    depth_bin = (centres[:, 1] - grid.z_min) / (grid.z_max - grid.z_min) * bins - 0.5  # [ZX]
    uv = torch.stack([column, depth_bin.expand_as(column)], dim=-1)  # [B, ZX, 2]
    sampled = sample_pixels(polar, uv)
    return (sampled.values * sampled.valid).reshape(polar.shape[0], -1, grid.nz, grid.nx)


# --- layers ----------------------------------------------------------------------------------------------------


def conv_norm(in_channels: int, out_channels: int, kernel: int = 3, dims: int = 2) -> nn.Sequential:
    """Conv (no bias) -> BatchNorm -> leaky ReLU 0.01: PanopticBEV's conv + in-place ABN."""
    conv, norm = (nn.Conv2d, nn.BatchNorm2d) if dims == 2 else (nn.Conv3d, nn.BatchNorm3d)
    return nn.Sequential(conv(in_channels, out_channels, kernel, padding=kernel // 2, bias=False),
                         norm(out_channels), nn.LeakyReLU(0.01))


def to_rows(features: Tensor, rows: int) -> Tensor:
    """The map ``[B, C, h, w]`` resized to ``rows`` rows (bilinear; unchanged when h = rows)."""
    if features.shape[2] == rows:
        return features
    return F.interpolate(features, size=(rows, features.shape[3]), mode="bilinear", align_corners=False)


class VerticalPathway(nn.Module):
    """Vertical FV features ``[B, C, h, w]`` -> polar BEV features ``[B, C, D, w]`` (depth bins x image columns)."""

    def __init__(self, channels: int, depth_bins: int, rows: int) -> None:
        super().__init__()
        self.rows, lattice = rows, channels // 2
        self.depth_estimation = nn.Sequential(
            conv_norm(channels, depth_bins), conv_norm(depth_bins, depth_bins), conv_norm(depth_bins, depth_bins)
        )
        self.attention_logits = nn.Sequential(conv_norm(rows, rows), nn.Conv2d(rows, 1, 1))  # over (bin, column)
        self.narrow = conv_norm(channels, lattice, 1)
        self.expand_depth = conv_norm(1, depth_bins, dims=3)  # [B, 1, C', R, w] -> the lattice [B, D, C', R, w]
        self.flatten_height = conv_norm(rows, 1, dims=3)  # rows as channels: [B, R, C', D, w] -> [B, 1, C', D, w]
        self.widen = conv_norm(lattice, channels, 1)

    def attention(self, features: Tensor) -> Tensor:
        """Per column, the share of each depth bin ``[B, 1, D, w]`` in (0, 1): where the column's content stands."""
        per_row = self.depth_estimation(features)  # [B, D, R, w]
        return self.attention_logits(per_row.transpose(1, 2)).sigmoid()  # rows as channels -> [B, 1, D, w]

    def lattice(self, features: Tensor) -> Tensor:
        """The volumetric lattice ``[B, D, C', R, w]``, weighted by the depth attention."""
        lattice = self.expand_depth(self.narrow(features)[:, None])  # [B, D, C', R, w]
        weight = self.attention(features)[:, 0, :, None, None, :]  # [B, D, 1, 1, w]
        return lattice * weight

    def forward(self, features: Tensor) -> Tensor:
        features = to_rows(features, self.rows)  # [B, C, R, w]
        lattice = self.lattice(features).permute(0, 3, 2, 1, 4)  # [B, R, C', D, w]
        return self.widen(self.flatten_height(lattice)[:, 0])  # [B, C, D, w]


class ErrorCorrection(nn.Module):
    """FV features ``[B, C, h, w]`` -> polar BEV ``[B, C, D, w]``: learnt per column, rows become depth bins."""

    def __init__(self, channels: int, depth_bins: int, rows: int) -> None:
        super().__init__()
        self.rows = rows
        self.flatten = nn.Conv2d(rows, channels, 3, padding=1, bias=False)  # rows as channels
        self.bottleneck = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.expand = nn.Conv2d(channels, depth_bins, 3, padding=1, bias=False)
        self.polar = nn.Conv2d(channels, channels, 3, padding=1, bias=False)

    def forward(self, features: Tensor) -> Tensor:
        per_row = to_rows(features, self.rows).transpose(1, 2)  # [B, R, C, w]
        per_bin = self.expand(self.bottleneck(self.flatten(per_row)))  # [B, D, C, w]
        return self.polar(per_bin.transpose(1, 2))  # [B, C, D, w]


class FlatPathway(nn.Module):
    """Flat FV features ``[B, C, h, w]`` -> BEV ``[B, C, Z, X]``: IPM, error correction where IPM is not confident."""

    def __init__(self, channels: int, depth_bins: int, rows: int, camera_height: float, pitch_deg: float) -> None:
        super().__init__()
        self.camera_height, self.pitch_deg = camera_height, pitch_deg
        self.narrow = conv_norm(channels, channels, 1)
        self.ipm_confidence = nn.Sequential(conv_norm(channels, channels), nn.Conv2d(channels, 1, 1))
        self.error_correction = ErrorCorrection(channels, depth_bins, rows)
        self.refine = nn.Sequential(conv_norm(channels, channels), conv_norm(channels, channels),
                                    nn.Conv2d(channels, channels, 3, padding=1))
        self.widen = conv_norm(channels, channels, 1)

    def forward(self, features: Tensor, intrinsics: Tensor, grid: VoxelGridSpec) -> Tensor:
        """``intrinsics [B, 3, 3]`` of the feature map."""
        features = self.narrow(features)
        ipm, _ = inverse_perspective_map(features, intrinsics, grid, self.camera_height, self.pitch_deg)
        wrong = 1 - self.ipm_confidence(ipm).sigmoid()  # [B, 1, Z, X]
        wrong_fv, covered = ground_to_image(wrong, intrinsics, features.shape[-2:], grid, self.camera_height,
                                            self.pitch_deg)  # [B, 1, h, w]
        corrected = self.error_correction(features * torch.where(covered, wrong_fv, torch.ones_like(wrong_fv)))
        flat = ipm + polar_to_grid(corrected, intrinsics, grid)
        return self.widen(flat + self.refine(flat))


class DenseTransformer(Lifting):
    """FeatureMap ``[B, C_in, h, w]`` -> VoxelFeatures ``[B, F, Y, Z, X]``: the merged BEV map per height."""

    def __init__(self, config: DenseTransformerConfig, in_channels: int) -> None:
        super().__init__()
        width = config.channels
        self.out_channels = config.out_channels
        self.narrow = conv_norm(in_channels, width, 1)
        self.split_logits = nn.Sequential(
            conv_norm(width, width // 2, 1), conv_norm(width // 2, width // 2), conv_norm(width // 2, width // 2),
            nn.Conv2d(width // 2, 2, 1, bias=False),
        )  # channel 0 vertical, 1 flat
        self.vertical = VerticalPathway(width, config.depth_bins, config.rows)
        self.flat = FlatPathway(width, config.depth_bins, config.rows, config.camera_height, config.camera_pitch)
        self.prepare_vertical, self.prepare_flat = conv_norm(width, width), conv_norm(width, width)
        self.merge = nn.Sequential(conv_norm(2 * width, width), conv_norm(width, config.out_channels, 1))

    def bev(self, features: FeatureMap, intrinsics: Tensor, image_size: tuple[int, int], grid: VoxelGridSpec) -> Tensor:
        """The merged BEV features ``[B, out_channels, Z, X]`` in the grid's layout (row k = k-th nearest slice)."""
        x = self.narrow(features.features)  # [B, C, h, w]
        vertical_share, flat_share = self.split_logits(x).softmax(dim=1).split(1, dim=1)  # [B, 1, h, w] each
        map_intrinsics = resize_intrinsics(intrinsics, image_size, (x.shape[-2], x.shape[-1]))
        vertical = polar_to_grid(self.vertical(x * vertical_share), map_intrinsics, grid)  # [B, C, Z, X]
        flat = self.flat(x * flat_share, map_intrinsics, grid)  # [B, C, Z, X]
        return self.merge(torch.cat([self.prepare_vertical(vertical), self.prepare_flat(flat)], dim=1))

    def forward(
        self,
        features: FeatureMap,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        grid: VoxelGridSpec,
        density: Tensor | None,
    ) -> VoxelFeatures:
        bev = self.bev(features, intrinsics, image_size, grid)  # [B, F, Z, X]
        batch, channels = bev.shape[:2]
        voxels = bev[:, :, None].expand(batch, channels, *grid.shape)  # [B, F, Y, Z, X], a view
        valid = torch.ones(1, 1, 1, 1, 1, dtype=torch.bool, device=bev.device).expand(batch, 1, *grid.shape)
        return VoxelFeatures(features=voxels, valid=valid)


def build_dense_transformer(config: DenseTransformerConfig) -> LiftingBuilder:
    """The part builder: binds the config, receives the lifted features' channel count."""
    return partial(DenseTransformer, config)


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return [
        spec(
            DenseTransformerConfig,
            build_dense_transformer,
            "PanopticBEV's dense transformer: vertical (depth-attention lattice) and flat (IPM + error correction) "
            "pathways merged in BEV, broadcast over height",
            capabilities={
                "output": "BEV features repeated over the grid's height cells",
                "reads_density": False,
            },
        )
    ]
