"""RGB reconstruction head of T-MAE: a feature image collapsed from the voxel grid -> pixels.

Two 3x3 conv layers, then a 1x1 conv to ``3 * s * s`` channels and a pixel shuffle back to the
image resolution (s = the feature stride). The output is unbounded: T-MAE trains it against
per-patch normalised pixels (MAE's norm_pix).
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.hookspecs import hookimpl
from letsmap.parts import HeadBuilder, HeadInputs
from letsmap.slots import PluginSpec


class RgbHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["rgb"] = "rgb"
    hidden: int = Field(128, ge=1)


class RgbHead(nn.Module):
    """``[N, C, h, w]`` feature image -> ``[N, 3, H, W]`` predicted (normalised) pixels."""

    def __init__(self, config: RgbHeadConfig, inputs: HeadInputs) -> None:
        super().__init__()
        self.stride = inputs.stride
        self.layers = nn.Sequential(
            nn.Conv2d(inputs.channels, config.hidden, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(config.hidden, config.hidden, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(config.hidden, 3 * inputs.stride**2, 1),
            nn.PixelShuffle(inputs.stride),
        )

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
        PluginSpec(
            kind="rgb",
            config=RgbHeadConfig,
            factory=build_rgb_head,
            capabilities={"input": "feature image [N, C, h, w]", "output": "pixels [N, 3, H, W]"},
            summary="RGB reconstruction head (conv + pixel shuffle) for T-MAE",
        )
    ]
