"""An example third-party LetsMap plugin: a BEV semantic head made of 1x1 convolutions.

It registers the head kind ``mlp_bev`` through the ``letsmap`` entry-point group of its own
distribution, exactly like the built-in plugins do.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.hookspecs import hookimpl
from letsmap.slots import PluginSpec


class MlpBevHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["mlp_bev"] = "mlp_bev"
    in_channels: int = Field(64, ge=1)
    hidden: int = Field(64, ge=1)
    num_classes: int = Field(8, ge=1)


class MlpBevHead(nn.Module):
    """BEV features ``[B, F, rows, cols]`` -> class logits ``[B, K, rows, cols]``."""

    def __init__(self, config: MlpBevHeadConfig) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(config.in_channels, config.hidden, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(config.hidden, config.num_classes, 1),
        )

    def forward(self, bev_features: Tensor) -> Tensor:
        return self.layers(bev_features)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [
        PluginSpec(
            kind="mlp_bev",
            config=MlpBevHeadConfig,
            factory=MlpBevHead,
            capabilities={"task": "bev", "output": "logits"},
            summary="1x1-conv MLP BEV head (example third-party plugin)",
        )
    ]
