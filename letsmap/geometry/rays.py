"""Camera rays: unit directions per pixel or per random patch, and sample distances along them.

Rays start at the camera centre; distances are measured along the unit direction, so the
camera-frame depth of a sample is ``distance * direction_z`` (``distance_to_depth``).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from letsmap.geometry.camera import backproject, pixel_grid


def ray_directions(uv: Tensor, intrinsics: Tensor) -> Tensor:
    """Unit camera-frame directions ``[..., N, 3]`` through pixels ``[..., N, 2]``."""
    points = backproject(uv, torch.ones_like(uv[..., 0]), intrinsics)
    return points / points.norm(dim=-1, keepdim=True)


def distance_to_depth(distance: Tensor, directions: Tensor) -> Tensor:
    """Camera-frame depth ``[..., N]`` of points at ``distance [..., N]`` along unit ``directions [..., N, 3]``."""
    return distance * directions[..., 2]


def sample_patches(
    batch: int,
    height: int,
    width: int,
    num_patches: int,
    patch_size: int,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Pixel centres ``[B, P * p * p, 2]`` (u, v) of P random square patches per image.

    Ordered patch by patch, each patch row-major, so ``.reshape(B, P, p, p, 2)`` recovers them.
    Drawn on the generator's device (CPU by default); move the result where it is needed.
    """
    device = generator.device if generator is not None else None
    top = torch.randint(0, height - patch_size + 1, (batch, num_patches, 1, 1), generator=generator, device=device)
    left = torch.randint(0, width - patch_size + 1, (batch, num_patches, 1, 1), generator=generator, device=device)
    offsets = pixel_grid(patch_size, patch_size, device=device, dtype=torch.long)  # [p, p, 2]
    uv = torch.stack([left + offsets[..., 0], top + offsets[..., 1]], dim=-1)  # [B, P, p, p, 2]
    return uv.reshape(batch, -1, 2).to(torch.float32)


def sample_along_rays(
    near: float,
    far: float,
    num_samples: int,
    shape: tuple[int, ...] = (),
    spacing: Literal["depth", "disparity", "log"] = "disparity",
    stratified: bool = True,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Ascending distances ``[*shape, S]`` in [near, far], S bins linear in depth, disparity or log depth.

    Stratified: one uniform draw inside each bin (training), made on the generator's device and
    moved to ``device``; otherwise the bin centres (evaluation, deterministic). Disparity spacing
    puts more samples near the camera, but its last bins are wide (1-40 m in 32 bins: ..., 17.7 m,
    40 m); log spacing keeps every bin the same relative width ((far / near)^(1/S)).
    """
    edges = torch.arange(num_samples, device=device, dtype=torch.float32) / num_samples  # [S] bin starts in [0, 1)
    if stratified:
        draw_device = generator.device if generator is not None else device
        jitter = torch.rand(*shape, num_samples, generator=generator, device=draw_device).to(device)
    else:
        jitter = torch.full((*shape, num_samples), 0.5, device=device)
    fraction = edges + jitter / num_samples  # [*shape, S]
    if spacing == "depth":
        return near + (far - near) * fraction
    if spacing == "log":
        return near * (far / near) ** fraction
    return 1.0 / (1.0 / near + (1.0 / far - 1.0 / near) * fraction)


def ray_points(directions: Tensor, distances: Tensor, origins: Tensor | None = None) -> Tensor:
    """Sample points ``[..., N, S, 3]`` at ``distances [..., N, S]`` along ``directions [..., N, 3]``.

    ``origins [..., N, 3]`` default to the camera centre (zero).
    """
    points = directions[..., None, :] * distances[..., None]
    return points if origins is None else points + origins[..., None, :]
