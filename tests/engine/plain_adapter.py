"""A semantic adapter without BatchNorm (a 1x1 projection of the finest map), for the torchrun test.

The built-in adapters and heads normalise with the batch statistics of each process's own share of
a batch (there is no SyncBatchNorm on CPU), so two processes training them differ from one by
design. With this adapter, the example package's BatchNorm-free ``mlp_bev`` head and a frozen
backbone (its BatchNorm in eval mode) a sample's forward pass does not depend on the other samples
of its batch, and two processes must train like one.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

from pydantic import BaseModel, ConfigDict
from torch import Tensor, nn

from letsmap.hookspecs import hookimpl
from letsmap.parts import Adapter, AdapterBuilder, FeatureMap, FeatureSpec
from letsmap.slots import PluginSpec


class PlainAdapterConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["plain_adapter"] = "plain_adapter"
    width: int = 8


class PlainAdapter(Adapter):
    """The finest backbone map ``[N, C, h, w]`` -> ``[N, width, h, w]``; no masking."""

    def __init__(self, config: PlainAdapterConfig, inputs: FeatureSpec) -> None:
        super().__init__()
        self._finest = min(range(len(inputs.strides)), key=lambda i: inputs.strides[i])
        self.out_channels, self.out_stride = config.width, inputs.strides[self._finest]
        self.project = nn.Conv2d(inputs.channels[self._finest], config.width, 1)

    def forward(self, features: list[Tensor], mask: Tensor | None = None) -> FeatureMap:
        return FeatureMap(features=self.project(features[self._finest]), stride=self.out_stride)


def build_plain_adapter(config: PlainAdapterConfig) -> AdapterBuilder:
    return partial(PlainAdapter, config)


@hookimpl
def letsmap_adapters() -> list[PluginSpec]:
    return [PluginSpec(kind="plain_adapter", config=PlainAdapterConfig, factory=build_plain_adapter)]
