"""Supervised depth for the geometric pathway: the rendered depth of camera 0 at t0 against true depth.

The upper bound of the diagnosis ladder (how well backbone + adapter + field + renderer can fit
depth at all) and a real feature for users with LiDAR or stereo depth. Rays are drawn as random
pixels with truth inside the field's [near, far]; the loss is L1 on depth, on inverse depth, or on
log depth (scale-free errors, like AbsRel).
"""

from __future__ import annotations

from typing import Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from letsmap.api import Batch, ModelOutputs, PluginSpec, PretextOutput, PretextTask, Requires, hookimpl, spec


class DepthSupervisedConfig(BaseModel):
    """4096 rays per image, L1 on log depth."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["depth_supervised"] = "depth_supervised"
    rays: int = Field(4096, ge=1, description="random pixels with truth rendered per image")
    target: Literal["depth", "inverse_depth", "log_depth"] = "log_depth"


def draw_supervised_pixels(truth: Tensor, near: float, far: float, count: int) -> tuple[Tensor, Tensor]:
    """``count`` random pixels of ``truth [B, H, W]`` with truth in [near, far]: uv ``[B, R, 2]``, valid ``[B, R]``.

    Drawn with replacement; an image with no such pixel has ``valid`` all False.
    """
    batch, height, width = truth.shape
    usable = ((truth >= near) & (truth <= far)).reshape(batch, -1).float()  # [B, HW]
    weights = torch.where(usable.sum(1, keepdim=True) > 0, usable, torch.ones_like(usable))
    index = torch.multinomial(weights, count, replacement=True)  # [B, R]
    valid = usable.gather(1, index) > 0
    uv = torch.stack([index % width, index // width], dim=-1).to(torch.float32)  # integer pixel centres (u, v)
    return uv, valid


def depth_error(depth: Tensor, truth: Tensor, target: str) -> Tensor:
    """Per-ray L1 error ``[...]`` between rendered and true depth in the chosen space."""
    if target == "depth":
        return (depth - truth).abs()
    if target == "inverse_depth":
        return (1 / depth.clamp(min=1e-3) - 1 / truth).abs()
    return (depth.clamp(min=1e-3).log() - truth.log()).abs()


class DepthSupervised(PretextTask):
    """Renders its rays with the forward's ``rays`` (the field on the geometric features)."""

    kind = "depth_supervised"
    reads = frozenset({"geometry"})

    def __init__(self, config: DepthSupervisedConfig) -> None:
        super().__init__()
        self.config = config

    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        if batch.depth is None:
            raise ValueError("depth_supervised: the dataset gives no depth truth (data.depth = true, or a depth root)")
        field = outputs.rays.field
        truth_map = batch.depth[:, 0, 0]  # [B, H, W]
        width = truth_map.shape[-1]
        uv, valid = draw_supervised_pixels(truth_map, field.near, field.far, self.config.rays)
        rays = outputs.rays.render(uv.to(truth_map.device))
        index = uv[..., 1].long() * width + uv[..., 0].long()  # [B, R]
        truth = truth_map.reshape(truth_map.shape[0], -1).gather(1, index)  # [B, R]
        error = depth_error(rays.depth.float(), truth.clamp(min=1e-3), self.config.target)
        loss = (error * valid).sum() / valid.sum().clamp(min=1)
        abs_rel = ((rays.depth.detach() - truth).abs() / truth.clamp(min=1e-3))[valid]
        logs = {"depth_supervised": loss.item()}
        if abs_rel.numel():
            logs["depth_abs_rel"] = abs_rel.mean().item()
        return PretextOutput(loss=loss, logs=logs)


def build_depth_supervised(config: DepthSupervisedConfig) -> DepthSupervised:
    return DepthSupervised(config)


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [
        spec(
            DepthSupervisedConfig,
            build_depth_supervised,
            "L1 of rendered vs true depth (depth, inverse or log) at random pixels with truth",
            requires=Requires(pathways=("geometric",), stage="pretrain", truth=("depth",)),
        )
    ]
