"""RGB reconstruction head of T-MAE: a feature image collapsed from the voxel grid -> pixels.

A stack of 3x3 conv layers (one per entry of ``dilations``, each with that dilation), then a 1x1
conv to ``3 * s * s`` channels and a pixel shuffle back to the image resolution (s = the head's
``stride``, by default the lifted features' stride; T-MAE collapses the voxel grid along rays at it,
so a coarser one renders fewer rays from the same grid). The receptive field is
``1 + 2 * sum(dilations)`` feature cells: the ``two_conv`` preset (two plain convs) sees 5 cells,
40 px at stride 8, less than two 28 px mask patches, so a masked patch at t0 holds little but the
mask token; ``few_patches`` (dilations 1, 2, 4, 2, 1) sees 21 cells, 168 px, six patches, so it can
fill a masked patch from its visible neighbours. The output is unbounded: T-MAE trains it against
per-patch normalised pixels (MAE's norm_pix) by default, or the pixels themselves (its ``target``).
"""

from __future__ import annotations

from functools import partial
from typing import Annotated, Literal

import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.api import HeadBuilder, HeadInputs, PluginSpec, Provides, hookimpl, spec

DILATION_PRESETS = {"two_conv": (1, 1), "few_patches": (1, 2, 4, 2, 1)}


class RgbHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["rgb"] = "rgb"
    hidden: int = Field(128, ge=1)
    dilations: list[Annotated[int, Field(ge=1)]] | Literal["two_conv", "few_patches"] = Field(
        "two_conv", min_length=1, description="one 3x3 conv per entry, with that dilation; or a preset name"
    )
    stride: int | None = Field(
        None, ge=1, description="pixels per feature cell of the image it renders; None: the lifted features' stride"
    )

    def dilation_stack(self) -> tuple[int, ...]:
        return DILATION_PRESETS[self.dilations] if isinstance(self.dilations, str) else tuple(self.dilations)

    def receptive_field(self) -> int:
        """Side of the square of feature cells one output cell sees."""
        return 1 + 2 * sum(self.dilation_stack())


class RgbHead(nn.Module):
    """``[N, C, h, w]`` feature image -> ``[N, 3, H, W]`` predicted (normalised) pixels."""

    def __init__(self, config: RgbHeadConfig, inputs: HeadInputs) -> None:
        super().__init__()
        self.stride = config.stride or inputs.stride
        layers: list[nn.Module] = []
        width = inputs.channels
        for dilation in config.dilation_stack():
            layers += [nn.Conv2d(width, config.hidden, 3, padding=dilation, dilation=dilation), nn.ReLU()]
            width = config.hidden
        layers += [nn.Conv2d(width, 3 * self.stride**2, 1), nn.PixelShuffle(self.stride)]
        self.layers = nn.Sequential(*layers)

    def forward(self, features: Tensor, image_size: tuple[int, int]) -> Tensor:
        pixels = self.layers(features)  # [N, 3, h * s, w * s]
        if tuple(pixels.shape[-2:]) != tuple(image_size):
            pixels = F.interpolate(pixels, size=image_size, mode="bilinear", align_corners=False)
        return pixels


def build_rgb_head(config: RgbHeadConfig) -> HeadBuilder:
    """The part builder: receives the feature width and stride."""
    return partial(RgbHead, config)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [
        spec(
            RgbHeadConfig,
            build_rgb_head,
            "RGB reconstruction head (dilated conv stack + pixel shuffle) for T-MAE",
            provides=Provides(head_role="rgb"),
        )
    ]
