"""Categorical depth lifting (LSS / SkyEye style): a voxel's feature is weighted by p(depth bin).

A 1x1 conv predicts ``bins`` depth logits per feature pixel (softmax over bins spaced linearly
in camera z over the grid's forward range). A voxel lifts the feature and the distribution at its
projection and keeps ``bins * p(z)`` (linear interpolation between bin centres), so a uniform
distribution gives weight 1 everywhere. The field's density multiplies in only when asked.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.api import (
    FeatureMap,
    Lifting,
    LiftingBuilder,
    PluginSpec,
    Provides,
    Requires,
    VoxelFeatures,
    VoxelGridSpec,
    hookimpl,
    lift_feature_image,
    spec,
)


class DepthDistributionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["depth_distribution"] = "depth_distribution"
    bins: int = Field(64, ge=2)
    use_density: bool = False  # also multiply by the geometric pathway's sigma


def bin_weights(grid: VoxelGridSpec, bins: int, device: torch.device) -> Tensor:
    """Hat-function weights ``[bins, Z]``: how much each depth bin counts for each voxel slice."""
    z = grid.z_min + (torch.arange(grid.nz, device=device) + 0.5) * grid.voxel_size  # [Z] slice centres
    position = (z - grid.z_min) / (grid.z_max - grid.z_min) * bins - 0.5  # in bin-centre units
    position = position.clamp(0, bins - 1)  # slices beyond the first/last bin centre take that bin alone
    centres = torch.arange(bins, device=device, dtype=position.dtype)[:, None]  # [bins, 1]
    return (1 - (position[None] - centres).abs()).clamp(min=0)  # [bins, Z]


class DepthDistributionLifting(Lifting):
    """V = lift(f) * bins * p(z | pixel) (* sigma)."""

    def __init__(self, config: DepthDistributionConfig, in_channels: int) -> None:
        super().__init__()
        self.out_channels = in_channels
        self.bins, self.use_density = config.bins, config.use_density
        self.depth_logits = nn.Conv2d(in_channels, config.bins, 1)

    def forward(
        self,
        features: FeatureMap,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        grid: VoxelGridSpec,
        density: Tensor | None,
    ) -> VoxelFeatures:
        channels = features.features.shape[1]
        probabilities = self.depth_logits(features.features).softmax(dim=1)  # [B, bins, h, w]
        joint = torch.cat([features.features, probabilities], 1)
        lifted, valid, visible = lift_feature_image(joint, features.visible, intrinsics, image_size, grid)
        # lifted [B, F + bins, Y, Z, X]
        weights = bin_weights(grid, self.bins, lifted.device).to(lifted.dtype)  # [bins, Z]
        depth_weight = torch.einsum("bnyzx,nz->byzx", lifted[:, channels:], weights)[:, None] * self.bins
        voxels = lifted[:, :channels] * depth_weight  # [B, F, Y, Z, X]
        if self.use_density:
            if density is None:
                raise ValueError("depth_distribution lifting: use_density needs a geometric pathway")
            voxels = voxels * density
        return VoxelFeatures(features=voxels, valid=valid, density=density, visible=visible)


def build_depth_distribution(config: DepthDistributionConfig) -> LiftingBuilder:
    """The part builder: binds the config, receives the lifted features' channel count."""
    return partial(DepthDistributionLifting, config)


def depth_distribution_requires(config: DepthDistributionConfig) -> Requires:
    """The geometric pathway's density only where ``use_density`` multiplies it in."""
    return Requires(pathways=("geometric",) if config.use_density else ())


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return [
        spec(
            DepthDistributionConfig,
            build_depth_distribution,
            "LSS-style categorical depth distribution lifting",
            requires=depth_distribution_requires,
            provides=Provides(visibility=True),
        )
    ]
