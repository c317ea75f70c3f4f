"""BEV semantic head: collapse the voxel grid along height, then a small 2D conv net -> class logits.

Height collapse options: ``mean`` (mean over the valid voxels of each column), ``learned``
(a softmax-weighted mean with one learned weight per height cell) or ``conv`` (a 3D conv whose
kernel spans the whole height, i.e. a linear map of the full column). ``dilations`` (one per layer,
1 when empty) widen what each cell sees: 3x3 layers of dilation d reach d cells further each, so a
label can draw on the facade in front of a hidden cell. Output rows and columns follow the BEV
convention (``letsmap.geometry.bev``), ``upsample`` BEV pixels per voxel. ``density_profile`` also
hands the 2D layers each column's density, one channel per height cell (log(1 + sigma), zero outside
the image): the geometry the photometric loss taught without labels, read directly rather than
only through the features it weights (the paper's head reads the weighted features alone).
"""

from __future__ import annotations

from functools import partial
from typing import Annotated, Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor, nn

from letsmap.api import (
    BevPrediction,
    HeadBuilder,
    HeadInputs,
    PluginSpec,
    Provides,
    VoxelFeatures,
    collapse_bev,
    hookimpl,
    spec,
)


class BevHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["bev"] = "bev"
    classes: int = Field(8, ge=1)  # KITTI-360-BEV: road, sidewalk, building, terrain, person, 2-wheeler, car, truck
    collapse: Literal["mean", "learned", "conv"] = "mean"
    hidden: int = Field(128, ge=1)
    layers: int = Field(2, ge=1)
    upsample: int = Field(1, ge=1)
    dilations: list[Annotated[int, Field(ge=1)]] = Field(default_factory=list)  # per conv layer; empty: all 1
    density_profile: bool = False  # the density column as channels beside the collapsed features; off in the paper

    @model_validator(mode="after")
    def _one_dilation_per_layer(self) -> BevHeadConfig:
        if self.dilations and len(self.dilations) != self.layers:
            raise ValueError(f"dilations: {len(self.dilations)} values for {self.layers} layers (one per layer)")
        return self


class BevHead(nn.Module):
    """VoxelFeatures ``[B, F, Y, Z, X]`` -> BevPrediction ``[B, K, Z * u, X * u]``."""

    def __init__(self, config: BevHeadConfig, inputs: HeadInputs) -> None:
        super().__init__()
        self.collapse, self.upsample, self.density_profile = config.collapse, config.upsample, config.density_profile
        height = inputs.grid.ny
        if config.density_profile and not inputs.density:
            raise ValueError("heads.bev.density_profile: the model has no geometric pathway, so no density to read")
        if config.collapse == "learned":
            self.height_logits = nn.Parameter(torch.zeros(height))
        elif config.collapse == "conv":
            self.height_conv = nn.Conv3d(inputs.channels, inputs.channels, kernel_size=(height, 1, 1))
        layers: list[nn.Module] = []
        width = inputs.channels + (height if config.density_profile else 0)
        for dilation in config.dilations or [1] * config.layers:
            conv = nn.Conv2d(width, config.hidden, 3, padding=dilation, dilation=dilation)
            layers += [conv, nn.BatchNorm2d(config.hidden), nn.ReLU()]
            width = config.hidden
        layers.append(nn.Conv2d(width, config.classes, 1))
        self.layers = nn.Sequential(*layers)

    def _collapse(self, voxels: VoxelFeatures) -> Tensor:
        valid = voxels.valid.to(voxels.features.dtype)
        if self.collapse == "mean":
            return collapse_bev(voxels.features, valid)
        if self.collapse == "learned":
            per_height = self.height_logits.softmax(0)[None, None, :, None, None]  # [1, 1, Y, 1, 1]
            return collapse_bev(voxels.features, valid * per_height)
        return collapse_bev(self.height_conv(voxels.features))  # [B, F, 1, Z, X] -> [B, F, Z, X]

    def _density_profile(self, voxels: VoxelFeatures) -> Tensor:
        """Each column's log(1 + sigma) as channels ``[B, Y, Z, X]`` in the BEV convention."""
        if voxels.density is None:
            raise ValueError("heads.bev.density_profile: the lifting passes no density to the head (choose one that "
                             "does, such as uniform, or turn density_profile off)")
        profile = torch.log1p(voxels.density.clamp(min=0)) * voxels.valid  # [B, 1, Y, Z, X]
        return collapse_bev(profile.transpose(1, 2))  # heights as channels, the mean over one slice: [B, Y, Z, X]

    def forward(self, voxels: VoxelFeatures) -> BevPrediction:
        bev = self._collapse(voxels)  # [B, F, rows, cols]
        if self.density_profile:
            bev = torch.cat([bev, self._density_profile(voxels)], dim=1)  # [B, F + Y, rows, cols]
        logits = self.layers(bev)  # [B, K, rows, cols]
        if self.upsample > 1:
            logits = F.interpolate(logits, scale_factor=self.upsample, mode="bilinear", align_corners=False)
        return BevPrediction(logits=logits)


def build_bev_head(config: BevHeadConfig) -> HeadBuilder:
    """The part builder: receives the voxel feature width and the grid."""
    return partial(BevHead, config)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [
        spec(
            BevHeadConfig,
            build_bev_head,
            "semantic BEV head: height collapse (mean / learned / conv) + 2D convs",
            provides=Provides(head_role="bev"),
            capabilities={"collapse": ["mean", "learned", "conv"]},
        )
    ]
