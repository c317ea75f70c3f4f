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


def exporting() -> bool:
    """Whether ``torch.export`` is tracing (never on torch versions before ``torch.compiler.is_exporting``)."""
    is_exporting = getattr(torch.compiler, "is_exporting", None)
    return bool(is_exporting is not None and is_exporting())


def grid_sample_float32(
    source: Tensor,
    grid: Tensor,
    mode: SampleMode = "bilinear",
    padding_mode: PaddingMode = "zeros",
) -> Tensor:
    """grid_sample (align_corners=False) with the grid and the arithmetic in at least float32.

    Half-precision grids cannot address pixels of wide images (bfloat16 steps are 1/128 of the
    extent near the edge), so reduced-precision sources are sampled in float32 and cast back,
    as CUDA autocast does for grid_sample. While ``torch.export`` traces (ONNX export), images
    ``[B, C, H, W]`` are sampled by ``gather_sample`` instead: the same values, and ONNX Runtime
    runs row gathers much faster than its GridSample kernel on CPU.
    """
    dtype = torch.promote_types(source.dtype, torch.float32)
    if exporting() and source.dim() == 4 and padding_mode != "reflection":
        return gather_sample(source.to(dtype), grid.to(dtype), mode, padding_mode).to(source.dtype)
    sampled = F.grid_sample(source.to(dtype), grid.to(dtype), mode=mode, padding_mode=padding_mode, align_corners=False)
    return sampled.to(source.dtype)


def gather_sample(
    source: Tensor, grid: Tensor, mode: SampleMode, padding_mode: Literal["zeros", "border"]
) -> Tensor:
    """``F.grid_sample(source [B, C, H, W], grid [B, h, w, 2], align_corners=False)`` -> ``[B, C, h, w]``
    written as row gathers of the corner pixels (what ONNX export traces; see ``grid_sample_float32``)."""
    batch, channels, height, width = source.shape
    rows = source.permute(0, 2, 3, 1).reshape(batch * height * width, channels)  # one row per pixel
    first_row = (torch.arange(batch, device=source.device) * (height * width)).reshape(batch, 1, 1)
    x = ((grid[..., 0] + 1) * width - 1) / 2  # [B, h, w] pixel coordinates, centres at integers
    y = ((grid[..., 1] + 1) * height - 1) / 2
    if padding_mode == "border":
        x, y = x.clamp(0, width - 1), y.clamp(0, height - 1)

    def pixel(xi: Tensor, yi: Tensor, weight: Tensor) -> Tensor:  # integer coordinates [B, h, w] -> [B, h, w, C]
        if padding_mode == "zeros":  # corners outside the image count 0
            weight = weight * ((xi >= 0) & (xi <= width - 1) & (yi >= 0) & (yi <= height - 1)).to(source.dtype)
        index = first_row + yi.clamp(0, height - 1).long() * width + xi.clamp(0, width - 1).long()
        return rows.index_select(0, index.reshape(-1)).reshape(*index.shape, channels) * weight[..., None]

    if mode == "nearest":
        sampled = pixel(torch.round(x), torch.round(y), torch.ones_like(x))
    else:
        x0, y0 = torch.floor(x), torch.floor(y)
        wx, wy = x - x0, y - y0
        sampled = (pixel(x0, y0, (1 - wx) * (1 - wy)) + pixel(x0 + 1, y0, wx * (1 - wy))
                   + pixel(x0, y0 + 1, (1 - wx) * wy) + pixel(x0 + 1, y0 + 1, wx * wy))  # fmt: skip
    return sampled.permute(0, 3, 1, 2)  # [B, C, h, w]
