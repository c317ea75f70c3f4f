"""Volume rendering along rays: weights from densities, expected depth, features and opacity.

alpha_i = 1 - exp(-sigma_i * delta_i), T_i = prod_{j<i} (1 - alpha_j) = exp(-sum_{j<i} sigma_j delta_j),
w_i = T_i * alpha_i, with delta_i = d_{i+1} - d_i and a large last delta (the ray ends in a wall).
The transmittance is computed from the summed optical depth, which is exact and stable.
``render_samples`` renders a density field (any function of camera-frame points) along pixel rays: each
sample's depth and weight, which ``expected_depth`` and ``opacity`` reduce per ray.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import torch
from torch import Tensor

from letsmap.geometry.chunking import map_chunks
from letsmap.geometry.rays import distance_to_depth, ray_directions, sample_along_rays


def render_weights(sigma: Tensor, distances: Tensor, last_delta: float = 1e10) -> Tensor:
    """Compositing weights ``[..., S]`` from densities and ascending distances ``[..., S]``."""
    deltas = torch.cat([distances[..., 1:] - distances[..., :-1], torch.full_like(distances[..., :1], last_delta)], -1)
    optical_depth = sigma * deltas  # [..., S]
    alpha = 1 - torch.exp(-optical_depth)
    before = torch.cat([torch.zeros_like(optical_depth[..., :1]), optical_depth[..., :-1]], dim=-1).cumsum(dim=-1)
    return alpha * torch.exp(-before)


def expected_depth(weights: Tensor, distances: Tensor) -> Tensor:
    """Expected termination distance ``[...]`` along each ray (0 contribution where opacity is 0)."""
    return (weights * distances).sum(dim=-1)


def expected_values(weights: Tensor, values: Tensor) -> Tensor:
    """Composite per-sample features or colours ``[..., S, F]`` -> ``[..., F]``."""
    return (weights[..., None] * values).sum(dim=-2)


def opacity(weights: Tensor) -> Tensor:
    """Accumulated opacity ``[...]`` in [0, 1]: 0 for an empty ray, 1 for one that hits a surface."""
    return weights.sum(dim=-1)


def render_samples(
    density: Callable[[Tensor, Tensor], Tensor],
    uv: Tensor,
    intrinsics: Tensor,
    near: float,
    far: float,
    samples: int,
    spacing: Literal["depth", "disparity", "log"],
    stratified: bool,
    chunk_size: int,
) -> tuple[Tensor, Tensor]:
    """Camera-frame depth of every sample and its compositing weight, ``[B, R, S]`` each, along the rays
    through pixels ``uv [B, R, 2]``.

    ``density(directions [B, r, 3], distances [B, r, S])`` gives sigma ``[B, r, S]`` at the points
    along unit camera rays; ``samples`` distances per ray in [near, far] (``sample_along_rays``),
    ``chunk_size`` rays at a time to bound memory.
    """

    def render(uv_chunk: Tensor) -> tuple[Tensor, Tensor]:
        directions = ray_directions(uv_chunk, intrinsics)  # [B, r, 3]
        distances = sample_along_rays(
            near, far, samples, shape=uv_chunk.shape[:2], spacing=spacing, stratified=stratified, device=uv.device
        )  # [B, r, S]
        weights = render_weights(density(directions, distances), distances)  # [B, r, S]
        return distance_to_depth(distances, directions[..., None, :]), weights

    return map_chunks(render, uv, chunk_size=chunk_size, dim=1)
