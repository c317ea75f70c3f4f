"""Uniform lifting (the paper): every voxel takes the 2D feature at its centre's projection, times sigma.

``weight = "occupancy"`` multiplies by 1 - exp(-sigma * voxel size) instead (``voxel_occupancy``):
the share of a ray that crosses the voxel and ends in it, bounded by 1, so a voxel deep inside a dense
object weighs no more than one on its surface. ``weight = "termination"`` also multiplies by the transmittance from the
camera (``ray_termination``): the probability that the camera's ray ends in the voxel, so the features
sit on the first surface each ray meets, as the depth the field renders does. Without a geometric
pathway (the no-geometry ablation) the features are lifted unweighted, so every voxel along a pixel's
ray holds the same feature.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

from pydantic import BaseModel, ConfigDict
from torch import Tensor

from letsmap.api import (
    FeatureMap,
    Lifting,
    LiftingBuilder,
    PluginSpec,
    Provides,
    VoxelFeatures,
    VoxelGridSpec,
    hookimpl,
    lift_feature_image,
    ray_termination,
    spec,
    voxel_occupancy,
)


class UniformLiftingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["uniform"] = "uniform"
    weight: Literal["density", "occupancy", "termination"] = "density"  # density: sigma itself (the paper)


class UniformLifting(Lifting):
    """V = lift(f) * w(sigma), w as ``weight`` says (lift(f) alone without density)."""

    def __init__(self, config: UniformLiftingConfig, in_channels: int) -> None:
        super().__init__()
        self.out_channels, self.weight = in_channels, config.weight

    def extra_repr(self) -> str:
        return f"weight={self.weight}"

    def _weights(self, density: Tensor, grid: VoxelGridSpec) -> Tensor:
        """Each voxel's weight ``[B, 1, Y, Z, X]`` from sigma at the voxel centres, as ``weight`` says."""
        if self.weight == "density":
            return density
        if self.weight == "occupancy":
            return voxel_occupancy(density, grid)
        return ray_termination(density, grid)

    def forward(
        self,
        features: FeatureMap,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        grid: VoxelGridSpec,
        density: Tensor | None,
    ) -> VoxelFeatures:
        lifted, valid, visible = lift_feature_image(features.features, features.visible, intrinsics, image_size, grid)
        if density is not None:
            lifted = lifted * self._weights(density, grid)
        return VoxelFeatures(features=lifted, valid=valid, density=density, visible=visible)


def build_uniform(config: UniformLiftingConfig) -> LiftingBuilder:
    """The part builder: binds the config, receives the lifted features' channel count."""
    return partial(UniformLifting, config)


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return [
        spec(
            UniformLiftingConfig,
            build_uniform,
            "uniform lifting of 2D features into the voxel grid, weighted by the field's density",
            provides=Provides(visibility=True),
        )
    ]
