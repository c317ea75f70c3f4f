"""BiFPN adapter of the geometric pathway: repeated top-down + bottom-up fusion of the backbone scales.

EfficientDet's fast normalised fusion: each node sums its inputs with learned non-negative weights
``relu(w) / (sum relu(w) + eps)``, then swish -> depthwise 3x3 -> pointwise 1x1 -> BatchNorm. The
output is the finest fused map, which the density field samples. Resampling between scales goes to
the exact neighbour size (nearest up, adaptive max-pool down), so odd map sizes (e.g. 448/32 = 14,
1344/8 = 168, or a 42-row tiny image) need no padding.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.api import Adapter, AdapterBuilder, FeatureMap, FeatureSpec, PluginSpec, hookimpl, spec


class BiFPNConfig(BaseModel):
    """Width and repeats: EfficientDet D0 is 64 / 3 (D1 88 / 4, D2 112 / 5, ...)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["bifpn"] = "bifpn"
    width: int = Field(64, ge=1)
    repeats: int = Field(3, ge=1)
    fusion_eps: float = Field(1e-4, gt=0)


class _FusionNode(nn.Module):
    """Weighted sum of same-size inputs, then swish -> depthwise 3x3 -> pointwise 1x1 -> BN."""

    def __init__(self, num_inputs: int, width: int, eps: float) -> None:
        super().__init__()
        self.weights = nn.Parameter(torch.ones(num_inputs))
        self.eps = eps
        self.depthwise = nn.Conv2d(width, width, 3, padding=1, groups=width, bias=False)
        self.pointwise = nn.Conv2d(width, width, 1)
        self.norm = nn.BatchNorm2d(width, momentum=0.01, eps=1e-3)

    def forward(self, inputs: list[Tensor]) -> Tensor:
        weights = F.relu(self.weights)
        weights = weights / (weights.sum() + self.eps)
        fused = sum(w * x for w, x in zip(weights, inputs, strict=True))
        return self.norm(self.pointwise(self.depthwise(F.silu(fused))))


def _resize_to(x: Tensor, like: Tensor) -> Tensor:
    """Nearest upsampling or max-pool downsampling of ``x`` to the spatial size of ``like``."""
    size = like.shape[-2:]
    if x.shape[-2] < size[0]:
        return F.interpolate(x, size=size, mode="nearest")
    return F.adaptive_max_pool2d(x, size)


class _BiFPNLayer(nn.Module):
    """One top-down then bottom-up pass over L levels (index 0 = finest).

    The last layer has no bottom-up pass: only its finest level is used, which that pass never changes.
    """

    def __init__(self, levels: int, width: int, eps: float, bottom_up: bool) -> None:
        super().__init__()
        # top-down nodes for levels L-2..0 (two inputs); bottom-up nodes for levels 1..L-1
        self.top_down = nn.ModuleList(_FusionNode(2, width, eps) for _ in range(levels - 1))
        self.bottom_up = nn.ModuleList(
            _FusionNode(2 if level == levels - 1 else 3, width, eps) for level in range(1, levels if bottom_up else 1)
        )

    def forward(self, levels: list[Tensor]) -> list[Tensor]:
        top_down = [levels[-1]]
        for node, level in zip(self.top_down, reversed(levels[:-1]), strict=True):
            top_down.insert(0, node([level, _resize_to(top_down[0], level)]))  # finest ends at index 0
        outputs = [top_down[0]]
        for i, node in enumerate(self.bottom_up, start=1):
            below = _resize_to(outputs[-1], levels[i])
            inputs = [levels[i], below] if i == len(levels) - 1 else [levels[i], top_down[i], below]
            outputs.append(node(inputs))
        return outputs


class BiFPNAdapter(Adapter):
    """1x1 projections of every backbone scale to ``width``, ``repeats`` BiFPN layers, finest level out."""

    def __init__(self, config: BiFPNConfig, inputs: FeatureSpec) -> None:
        super().__init__()
        self.out_channels = config.width
        self.out_stride = min(inputs.strides)
        self._order = sorted(range(len(inputs.strides)), key=lambda i: inputs.strides[i])  # fine -> coarse
        self.project = nn.ModuleList(
            nn.Sequential(nn.Conv2d(inputs.channels[i], config.width, 1), nn.BatchNorm2d(config.width, 0.01, 1e-3))
            for i in self._order
        )
        self.layers = nn.ModuleList(
            _BiFPNLayer(len(inputs.strides), config.width, config.fusion_eps, bottom_up=i < config.repeats - 1)
            for i in range(config.repeats)
        )

    def forward(self, features: list[Tensor], mask: Tensor | None = None) -> FeatureMap:
        if mask is not None:
            raise ValueError("bifpn adapter: the geometric pathway sees the unmasked image; use masked_conv for masks")
        levels = [proj(features[i]) for proj, i in zip(self.project, self._order, strict=True)]
        for layer in self.layers:
            levels = layer(levels)
        return FeatureMap(features=levels[0], stride=self.out_stride)  # [N, width, H/s0, W/s0]


def build_bifpn(config: BiFPNConfig) -> AdapterBuilder:
    """The part builder: binds the config, receives the backbone's strides and channels."""
    return partial(BiFPNAdapter, config)


@hookimpl
def letsmap_adapters() -> list[PluginSpec]:
    return [
        spec(
            BiFPNConfig,
            build_bifpn,
            "BiFPN (EfficientDet fast normalised fusion) for the geometric pathway",
            capabilities={"output": "finest input stride"},
        )
    ]
