"""Front-view semantic head of SkyEye's pretraining (role ``fv_semantics``): a perspective frustum -> FV classes.

Its input is a frustum of voxel features seen from a camera, ``[N, F, D, h, w]``: D depth samples along
the rays of an h x w feature image at the head's ``stride`` (the pretext resamples the warped grid
into it). SkyEye's head: the mean over the D samples, a 1x1 conv to ``classes`` logits, bilinear
upsampling to the image. The default classes are SkyEye's 10 merged KITTI-360 FV classes (road,
sidewalk, construction, vegetation, terrain, sky, person, 2-wheeler, car, truck).
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from letsmap.api import HeadBuilder, HeadInputs, PluginSpec, Provides, hookimpl, spec


class FvSemanticHeadConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["fv_semantic"] = "fv_semantic"
    classes: int = Field(10, ge=1, description="FV classes (SkyEye's KITTI-360 set: 10)")
    stride: int | None = Field(
        None, ge=1, description="pixels per cell of the frustum's feature image; None: the lifted features' stride"
    )


class FvSemanticHead(nn.Module):
    """Frustum ``[N, F, D, h, w]`` -> FV logits ``[N, K, H, W]``."""

    def __init__(self, config: FvSemanticHeadConfig, inputs: HeadInputs) -> None:
        super().__init__()
        self.stride = config.stride or inputs.stride
        self.classes = config.classes
        self.classifier = nn.Conv2d(inputs.channels, config.classes, 1)

    def forward(self, frustum: Tensor, image_size: tuple[int, int]) -> Tensor:
        logits = self.classifier(frustum.mean(dim=2))  # [N, K, h, w]: the mean along every ray
        if tuple(logits.shape[-2:]) != tuple(image_size):
            logits = F.interpolate(logits, size=image_size, mode="bilinear", align_corners=False)
        return logits


def build_fv_semantic_head(config: FvSemanticHeadConfig) -> HeadBuilder:
    """The part builder: receives the voxel feature width and the lifted features' stride."""
    return partial(FvSemanticHead, config)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return [
        spec(
            FvSemanticHeadConfig,
            build_fv_semantic_head,
            "SkyEye's FV semantic head: mean over a frustum's depth samples + 1x1 conv -> FV class logits",
            provides=Provides(head_role="fv_semantics"),
        )
    ]
