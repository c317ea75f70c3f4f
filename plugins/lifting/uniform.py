"""Uniform lifting (the paper): every voxel takes the 2D feature at its centre's projection, times sigma.

Without a geometric pathway (the no-geometry ablation) the features are lifted unweighted, so
every voxel along a pixel's ray holds the same feature.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict
from torch import Tensor

from letsmap.geometry.camera import resize_intrinsics
from letsmap.geometry.voxels import VoxelGridSpec, lift_uniform
from letsmap.hookspecs import hookimpl
from letsmap.parts import FeatureMap, Lifting, LiftingBuilder, VoxelFeatures
from letsmap.slots import PluginSpec


class UniformLiftingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["uniform"] = "uniform"


def lift_feature_map(
    features: FeatureMap, intrinsics: Tensor, image_size: tuple[int, int], grid: VoxelGridSpec
) -> tuple[Tensor, Tensor, Tensor | None]:
    """Uniformly lifted features ``[B, F, Y, Z, X]``, validity ``[B, 1, Y, Z, X]`` and visible share (or None).

    The visible map is lifted like a feature channel, so a voxel projecting onto a mask border
    gets a fractional share.
    """
    maps = features.features
    if features.visible is not None:
        maps = torch.cat([maps, features.visible.to(maps.dtype)], dim=1)
    feature_intrinsics = resize_intrinsics(intrinsics, image_size, tuple(maps.shape[-2:]))
    identity = torch.eye(4, dtype=torch.float64, device=maps.device).expand(maps.shape[0], 4, 4)
    lifted = lift_uniform(maps, feature_intrinsics, identity, grid)  # values [B, F(+1), Y, Z, X]
    if features.visible is None:
        return lifted.values, lifted.valid, None
    return lifted.values[:, :-1], lifted.valid, lifted.values[:, -1:]


class UniformLifting(Lifting):
    """V = lift(f) * sigma (or lift(f) alone without density)."""

    def __init__(self, config: UniformLiftingConfig, in_channels: int) -> None:
        super().__init__()
        self.out_channels = in_channels

    def forward(
        self,
        features: FeatureMap,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        grid: VoxelGridSpec,
        density: Tensor | None,
    ) -> VoxelFeatures:
        lifted, valid, visible = lift_feature_map(features, intrinsics, image_size, grid)
        if density is not None:
            lifted = lifted * density
        return VoxelFeatures(features=lifted, valid=valid, density=density, visible=visible)


def build_uniform(config: UniformLiftingConfig) -> LiftingBuilder:
    """The part builder: binds the config, receives the lifted features' channel count."""
    return partial(UniformLifting, config)


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return [
        PluginSpec(
            kind="uniform",
            config=UniformLiftingConfig,
            factory=build_uniform,
            capabilities={"uses_density": True, "visibility": True},
            summary="uniform lifting of 2D features into the voxel grid, weighted by the field's density",
        )
    ]
