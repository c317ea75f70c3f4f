"""SkyEye's BEV semantic head: the plain mean of the voxel grid over height, then a 1x1 conv -> class logits.

Unlike the ``bev`` head (a mean over the valid voxels and a small conv net) every height cell counts
and one linear map classifies each column, as SkyEye's BEVSemHead. ``upsample`` > 1 resizes the
logits bilinearly (SkyEye upsamples to the label raster; ``bev_ce`` and the evaluation resize to it
anyway). Rows and columns follow the BEV convention.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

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


class SkyEyeBevHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["skyeye_bev"] = "skyeye_bev"
    classes: int = Field(8, ge=1)  # KITTI-360-BEV: road, sidewalk, building, terrain, person, 2-wheeler, car, truck
    upsample: int = Field(1, ge=1)


class SkyEyeBevHead(nn.Module):
    """VoxelFeatures ``[B, F, Y, Z, X]`` -> BevPrediction ``[B, K, Z * u, X * u]``."""

    def __init__(self, config: SkyEyeBevHeadConfig, inputs: HeadInputs) -> None:
        super().__init__()
        self.upsample = config.upsample
        self.classifier = nn.Conv2d(inputs.channels, config.classes, 1)

    def forward(self, voxels: VoxelFeatures) -> BevPrediction:
        logits = self.classifier(collapse_bev(voxels.features))  # [B, K, rows, cols]
        if self.upsample > 1:
            logits = F.interpolate(logits, scale_factor=self.upsample, mode="bilinear", align_corners=False)
        return BevPrediction(logits=logits)


def build_skyeye_bev_head(config: SkyEyeBevHeadConfig) -> HeadBuilder:
    return partial(SkyEyeBevHead, config)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [
        spec(
            SkyEyeBevHeadConfig,
            build_skyeye_bev_head,
            "SkyEye's BEV head: plain mean over height + 1x1 conv",
            provides=Provides(head_role="bev"),
            capabilities={"collapse": ["mean"]},
        )
    ]
