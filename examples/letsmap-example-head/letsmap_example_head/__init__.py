"""An example third-party LetsMap plugin: a BEV semantic head made of per-cell MLP layers.

It registers the head kind ``mlp_bev`` through the ``letsmap`` entry-point group of its own
distribution, exactly like the built-in plugins do, imports only ``letsmap.api`` and follows the
head contract: the factory returns a builder that receives ``HeadInputs`` (voxel feature width,
grid) and builds a module mapping ``VoxelFeatures`` to a ``BevPrediction`` (the ``bev`` head role).
"""

from __future__ import annotations

from functools import partial
from typing import Literal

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


class MlpBevHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["mlp_bev"] = "mlp_bev"
    hidden: int = Field(64, ge=1)
    classes: int = Field(8, ge=1)


class MlpBevHead(nn.Module):
    """Voxels ``[B, F, Y, Z, X]`` -> mean over valid heights -> 1x1 convs -> logits ``[B, K, Z, X]``."""

    def __init__(self, config: MlpBevHeadConfig, inputs: HeadInputs) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(inputs.channels, config.hidden, 1),
            nn.ReLU(),
            nn.Conv2d(config.hidden, config.classes, 1),
        )

    def forward(self, voxels: VoxelFeatures) -> BevPrediction:
        bev = collapse_bev(voxels.features, voxels.valid.to(voxels.features.dtype))  # [B, F, rows, cols]
        return BevPrediction(logits=self.layers(bev))


def build_mlp_bev_head(config: MlpBevHeadConfig) -> HeadBuilder:
    return partial(MlpBevHead, config)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    summary = "per-cell MLP BEV head (example third-party plugin)"
    return [spec(MlpBevHeadConfig, build_mlp_bev_head, summary, provides=Provides(head_role="bev"))]
