"""Two BEV heads that cannot be exported to ONNX: one says so in its spec, one leaves the graph in forward."""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict
from torch import nn

from letsmap.deploy.onnx_export import ONNX_UNSUPPORTED
from letsmap.hookspecs import hookimpl
from letsmap.parts import BevPrediction, HeadInputs, VoxelFeatures
from letsmap.slots import PluginSpec


class NumpyBevConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["numpy_bev"] = "numpy_bev"


class DeclaredBevConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["declared_bev"] = "declared_bev"


class NumpyBevHead(nn.Module):
    """Mean over height, then a 1x1 conv, with a round trip through NumPy (which no tracer can follow)."""

    def __init__(self, config: BaseModel, inputs: HeadInputs) -> None:
        super().__init__()
        self.conv = nn.Conv2d(inputs.channels, 8, 1)

    def forward(self, voxels: VoxelFeatures) -> BevPrediction:
        pooled = torch.from_numpy(voxels.features.mean(2).detach().numpy())  # [B, F, Z, X]
        return BevPrediction(logits=self.conv(pooled))


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [
        PluginSpec(kind="numpy_bev", config=NumpyBevConfig, factory=lambda c: partial(NumpyBevHead, c)),
        PluginSpec(
            kind="declared_bev",
            config=DeclaredBevConfig,
            factory=lambda c: partial(NumpyBevHead, c),
            capabilities={ONNX_UNSUPPORTED: "it pools through NumPy"},
        ),
    ]
