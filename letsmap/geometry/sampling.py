"""Bilinear sampling of images at pixel coordinates, with the project's pixel-centre convention.

grid_sample is always called with ``align_corners=False``; a pixel coordinate u maps to the
normalised x_n = (2u + 1) / W - 1, so pixel centres sit at integers and the image covers
[-0.5, W - 0.5]. A sample is valid when it falls inside that extent.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

SampleMode = Literal["bilinear", "nearest"]
PaddingMode = Literal["zeros", "border", "reflection"]


class Masked(NamedTuple):
    """Values with a boolean validity mask of the same shape but a channel dim of 1."""

    values: Tensor  # [B, C, ...]
    valid: Tensor  # [B, 1, ...] bool


def pixels_to_grid(uv: Tensor, height: int, width: int) -> Tensor:
    """Normalise pixel coordinates ``[..., 2]`` (u, v) to grid_sample's [-1, 1] (align_corners=False)."""
    u_n = (2 * uv[..., 0] + 1) / width - 1
    v_n = (2 * uv[..., 1] + 1) / height - 1
    return torch.stack([u_n, v_n], dim=-1)


def in_image(uv: Tensor, height: int, width: int) -> Tensor:
    """Bool ``[...]``: pixel coordinates ``[..., 2]`` inside the image extent [-0.5, W - 0.5] x [-0.5, H - 0.5]."""
    u, v = uv[..., 0], uv[..., 1]
    return (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)


def sample_pixels(
    image: Tensor,
    uv: Tensor,
    mode: SampleMode = "bilinear",
    padding_mode: PaddingMode = "border",
) -> Masked:
    """Sample images ``[B, C, H, W]`` at pixels ``[B, *S, 2]`` -> values ``[B, C, *S]``, valid ``[B, 1, *S]``."""
    batch, _, height, width = image.shape
    sample_shape = uv.shape[1:-1]
    grid = pixels_to_grid(uv.reshape(batch, 1, -1, 2), height, width)  # [B, 1, N, 2]
    values = grid_sample_float32(image, grid, mode=mode, padding_mode=padding_mode)  # [B, C, 1, N]
    valid = in_image(uv, height, width)[:, None]  # [B, 1, *S]
    return Masked(values=values.reshape(batch, -1, *sample_shape), valid=valid)


def grid_sample_float32(
    source: Tensor,
    grid: Tensor,
    mode: SampleMode = "bilinear",
    padding_mode: PaddingMode = "zeros",
) -> Tensor:
    """grid_sample (align_corners=False) with the grid and the arithmetic in at least float32.

    Half-precision grids cannot address pixels of wide images (bfloat16 steps are 1/128 of the
    extent near the edge), so reduced-precision sources are sampled in float32 and cast back,
    as CUDA autocast does for grid_sample.
    """
    dtype = torch.promote_types(source.dtype, torch.float32)
    sampled = F.grid_sample(source.to(dtype), grid.to(dtype), mode=mode, padding_mode=padding_mode, align_corners=False)
    return sampled.to(source.dtype)
