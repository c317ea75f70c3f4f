"""SkyEye's lifting (Gosala et al., CVPR 2023): image features x an implicit depth distribution, then 3D convs.

From the adapter's feature map (SkyEye: the merged stride-8 maps of its EfficientDet neck) a 1x1 conv
gives the lifted features (``features``, 128) and a depth network (two 3x3 conv + BatchNorm + leaky
ReLU layers of ``depth_hidden`` channels, then a 1x1 conv) gives ``bins`` logits per pixel, a softmax
over depth bins spaced linearly in camera z over the grid's forward range. Each voxel takes the
features at its projection times the probability of its depth (bins = the grid's Z slices is SkyEye's
one bin per slice; other counts interpolate between bin centres), with no rescaling: a voxel's feature is
``p(z) * f``. ``conv3d_layers`` 3x3x3 convs (BatchNorm, leaky ReLU 0.01) to ``out_channels`` (64) finish it.
The implicit depth is never supervised: only the losses on the voxel grid shape it.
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
    VoxelFeatures,
    VoxelGridSpec,
    hookimpl,
    lift_feature_image,
    spec,
)

from .depth_distribution import bin_weights


class SkyEyeLiftingConfig(BaseModel):
    """SkyEye's DenseVoxelGrid widths; ``bins`` 88 = the Z slices of its KITTI-360 grid (52.4 m / 0.595 m)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["skyeye"] = "skyeye"
    features: int = Field(128, ge=1, description="width of the lifted features (1x1 conv of the adapter's)")
    depth_hidden: int = Field(256, ge=1, description="width of the depth network's two 3x3 convs")
    bins: int = Field(88, ge=2, description="depth bins over the grid's forward range; the grid's Z: one per slice")
    out_channels: int = Field(64, ge=1, description="voxel feature width after the 3D convs")
    conv3d_layers: int = Field(2, ge=0, description="3x3x3 conv + BatchNorm + leaky ReLU layers on the grid")
    negative_slope: float = Field(0.01, ge=0, description="leaky ReLU slope (SkyEye's in-place ABN default)")


def _conv_norm_act(conv: nn.Module, norm: nn.Module, slope: float) -> nn.Sequential:
    return nn.Sequential(conv, norm, nn.LeakyReLU(slope))


class SkyEyeLifting(Lifting):
    """V = conv3d(lift(f) * p(z | pixel)); ``valid`` is the projection's (the convs fill invalid voxels too)."""

    def __init__(self, config: SkyEyeLiftingConfig, in_channels: int) -> None:
        super().__init__()
        slope, hidden = config.negative_slope, config.depth_hidden
        self.bins = config.bins
        self.reduce = nn.Conv2d(in_channels, config.features, 1)
        self.depth_network = nn.Sequential(
            _conv_norm_act(nn.Conv2d(in_channels, hidden, 3, padding=1), nn.BatchNorm2d(hidden), slope),
            _conv_norm_act(nn.Conv2d(hidden, hidden, 3, padding=1), nn.BatchNorm2d(hidden), slope),
            nn.Conv2d(hidden, config.bins, 1),
        )
        layers, width = [], config.features
        for _ in range(config.conv3d_layers):
            layers.append(_conv_norm_act(nn.Conv3d(width, config.out_channels, 3, padding=1),
                                         nn.BatchNorm3d(config.out_channels), slope))
            width = config.out_channels
        self.convs = nn.Sequential(*layers)
        self.out_channels = width

    def depth_distribution(self, features: Tensor) -> Tensor:
        """The implicit depth distribution ``[N, bins, h, w]`` (softmax over bins) of adapter features."""
        return self.depth_network(features).softmax(dim=1)

    def forward(
        self,
        features: FeatureMap,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        grid: VoxelGridSpec,
        density: Tensor | None,
    ) -> VoxelFeatures:
        lifted_features = self.reduce(features.features)  # [B, F, h, w]
        channels = lifted_features.shape[1]
        joint = torch.cat([lifted_features, self.depth_distribution(features.features)], dim=1)
        lifted, valid, visible = lift_feature_image(joint, features.visible, intrinsics, image_size, grid)
        # lifted [B, F + bins, Y, Z, X]: features and every bin's probability at each voxel's projection
        weights = bin_weights(grid, self.bins, lifted.device).to(lifted.dtype)  # [bins, Z]
        depth = torch.einsum("bnyzx,nz->byzx", lifted[:, channels:], weights)[:, None]  # [B, 1, Y, Z, X]
        voxels = self.convs(lifted[:, :channels] * depth)  # [B, out, Y, Z, X]
        return VoxelFeatures(features=voxels, valid=valid, density=density, visible=visible)


def build_skyeye_lifting(config: SkyEyeLiftingConfig) -> LiftingBuilder:
    """The part builder: binds the config, receives the lifted features' channel count."""
    return partial(SkyEyeLifting, config)


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return [
        spec(
            SkyEyeLiftingConfig,
            build_skyeye_lifting,
            "SkyEye's lifting: features x implicit depth-bin softmax along each ray, then 3D convs",
            capabilities={"depth": "implicit, unsupervised (softmax over bins)"},
        )
    ]
