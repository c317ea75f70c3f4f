"""Masked-convolution adapter of the semantic pathway (SparK semantics).

The mask is given at the backbone's mask granularity and resized (nearest) to the feature stride.
Every layer runs densely and its output is multiplied by the visible map again, so nothing computed
at a masked position leaks into the next layer; BatchNorm statistics use visible positions only.
At the end the masked positions are densified with a learnable mask token: the common token
``[M]`` that fills the masked regions of the voxel grid (see ``letsmap.model``).
Scales: every backbone map is projected (1x1) to ``width``, upsampled to the finest stride and summed.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.api import Adapter, AdapterBuilder, FeatureMap, FeatureSpec, PluginSpec, Provides, hookimpl, spec


class MaskedConvConfig(BaseModel):
    """Five 3x3 masked conv layers (the paper) of ``width`` channels."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["masked_conv"] = "masked_conv"
    width: int = Field(64, ge=1)
    layers: int = Field(5, ge=1)


class MaskedBatchNorm(nn.BatchNorm2d):
    """BatchNorm whose batch statistics are taken over visible positions only.

    The statistics are summed in float32 whatever the autocast dtype (bf16 sums over many pixels
    lose the mean, and the running buffers stay float32); the output has the input's dtype.
    """

    def forward(self, x: Tensor, visible: Tensor | None = None) -> Tensor:  # x [N, C, h, w], visible [N, 1, h, w]
        if visible is None or not self.training:
            return super().forward(x)
        dtype, x = x.dtype, x.float()
        weight = visible.to(x.dtype)
        count = weight.sum().clamp(min=1.0)
        mean = (x * weight).sum(dim=(0, 2, 3)) / count  # [C]
        var = (((x - mean[None, :, None, None]) ** 2) * weight).sum(dim=(0, 2, 3)) / count
        with torch.no_grad():
            unbiased = var * count / (count - 1).clamp(min=1.0)
            self.running_mean.lerp_(mean, self.momentum)
            self.running_var.lerp_(unbiased, self.momentum)
            self.num_batches_tracked += 1
        normalised = (x - mean[None, :, None, None]) / torch.sqrt(var[None, :, None, None] + self.eps)
        return (normalised * self.weight[None, :, None, None] + self.bias[None, :, None, None]).to(dtype)


def visible_at(mask: Tensor | None, size: tuple[int, int]) -> Tensor | None:
    """Visible map ``[N, 1, h, w]`` bool at a feature size from a mask ``[N, H/g, W/g]`` (True = masked)."""
    if mask is None:
        return None
    return F.interpolate((~mask)[:, None].float(), size=size, mode="nearest") > 0.5


def _remask(x: Tensor, visible: Tensor | None) -> Tensor:
    return x if visible is None else x * visible.to(x.dtype)


class MaskedConvAdapter(Adapter):
    """Project + merge scales, ``layers`` x (conv 3x3 -> masked BN -> ReLU -> re-mask), densify with [M]."""

    def __init__(self, config: MaskedConvConfig, inputs: FeatureSpec) -> None:
        super().__init__()
        self.out_channels = config.width
        self.out_stride = min(inputs.strides)
        self.project = nn.ModuleList(nn.Conv2d(c, config.width, 1) for c in inputs.channels)
        self.convs = nn.ModuleList(
            nn.Conv2d(config.width, config.width, 3, padding=1, bias=False) for _ in range(config.layers)
        )
        self.norms = nn.ModuleList(MaskedBatchNorm(config.width) for _ in range(config.layers))
        self.mask_token = nn.Parameter(torch.empty(1, config.width, 1, 1))
        nn.init.trunc_normal_(self.mask_token, std=0.02)
        self._finest = min(range(len(inputs.strides)), key=lambda i: inputs.strides[i])

    def forward(self, features: list[Tensor], mask: Tensor | None = None) -> FeatureMap:
        size = features[self._finest].shape[-2:]
        visible = visible_at(mask, size)  # [N, 1, h, w] or None
        x = sum(
            F.interpolate(_remask(proj(f), visible_at(mask, f.shape[-2:])), size=size, mode="nearest")
            for proj, f in zip(self.project, features, strict=True)
        )
        x = _remask(x, visible)
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = _remask(F.relu(norm(conv(x), visible)), visible)  # [N, width, h, w]
        if visible is not None:
            x = torch.where(visible, x, self.mask_token.to(x.dtype))
        return FeatureMap(features=x, stride=self.out_stride, visible=visible)


def build_masked_conv(config: MaskedConvConfig) -> AdapterBuilder:
    """The part builder: binds the config, receives the backbone's strides and channels."""
    return partial(MaskedConvAdapter, config)


@hookimpl
def letsmap_adapters() -> list[PluginSpec]:
    return [
        spec(
            MaskedConvConfig,
            build_masked_conv,
            "SparK-style masked convolutions with a learnable mask token, for the semantic pathway",
            provides=Provides(masking=True),
            capabilities={"output": "finest input stride"},
        )
    ]
