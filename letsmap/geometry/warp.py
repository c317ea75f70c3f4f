"""Image warping between two cameras: inverse (sample the source), composite (sample it along rays) and forward
(splat the source).

Naming follows view synthesis: the *target* view is the one being synthesised, the *source* view
is the one whose image supplies the colours. Depths are camera-frame z (see ``camera``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from letsmap.geometry.camera import backproject, pixel_grid, project
from letsmap.geometry.sampling import Masked, sample_pixels
from letsmap.geometry.se3 import transform_points

_CORNER_OFFSETS = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0))


def _pixels_to_points(depth: Tensor, intrinsics: Tensor) -> Tensor:
    """Back-project every pixel of a depth map ``[B, 1, H, W]`` -> float32 camera-frame points ``[B, H*W, 3]``.

    Float32 even under mixed precision: half types cannot hold pixel indices above 2048 (bfloat16: 256).
    """
    batch, _, height, width = depth.shape
    uv = pixel_grid(height, width, device=depth.device).reshape(1, -1, 2)  # [1, HW, 2]
    return backproject(uv, depth.reshape(batch, -1).float(), intrinsics)


def _front_depth(flat_index: Tensor, depth: Tensor, bilinear: Tensor, keep: Tensor, num_targets: int) -> Tensor:
    """Nearest depth ``[M]`` covering the target pixel of each of M splat contributions (1 where dropped).

    A surface covers a target pixel when one of its source pixels lands within half a pixel of
    it (bilinear weight >= 0.25); far-off contributions only count where nothing covers the
    pixel, so a grazing neighbour cannot hide the surface that is really there.
    """
    empty = torch.full((num_targets,), torch.inf, dtype=depth.dtype, device=depth.device)
    covering = torch.where(keep & (bilinear >= 0.25), depth, torch.inf)
    front_covering = empty.scatter_reduce(0, flat_index, covering, reduce="amin")[flat_index]
    front_any = empty.scatter_reduce(0, flat_index, torch.where(keep, depth, torch.inf), reduce="amin")[flat_index]
    front = torch.where(torch.isfinite(front_covering), front_covering, front_any)
    return torch.where(keep, front, 1.0)


def inverse_warp(
    source_image: Tensor,
    target_depth: Tensor,
    target_intrinsics: Tensor,
    source_intrinsics: Tensor,
    target_to_source: Tensor,
    min_depth: float = 1e-3,
) -> Masked:
    """Synthesise the target view by sampling the source image at ``K_s T d K_t^-1 p``.

    source_image ``[B, C, Hs, Ws]``; target_depth ``[B, 1, H, W]`` (z in the target camera);
    intrinsics ``[B, 3, 3]``; target_to_source ``[B, 4, 4]`` maps target-camera points into the
    source camera. Returns the image ``[B, C, H, W]`` (bilinear, border padding) and validity
    ``[B, 1, H, W]``: positive depth in both cameras and a projection inside the source image.
    """
    batch, _, height, width = target_depth.shape
    points = transform_points(target_to_source, _pixels_to_points(target_depth, target_intrinsics))  # [B, HW, 3]
    projection = project(points, source_intrinsics, min_depth)
    sampled = sample_pixels(source_image, projection.uv)  # values [B, C, HW], valid [B, 1, HW]
    valid = sampled.valid & (projection.depth > min_depth)[:, None] & (target_depth.reshape(batch, 1, -1) > min_depth)
    return Masked(values=sampled.values.reshape(batch, -1, height, width), valid=valid.reshape(batch, 1, height, width))


def composite_warp(
    source_image: Tensor,
    uv: Tensor,
    sample_depth: Tensor,
    weights: Tensor,
    target_intrinsics: Tensor,
    source_intrinsics: Tensor,
    target_to_source: Tensor,
    min_depth: float = 1e-3,
    min_weight: float = 0.5,
) -> Masked:
    """Synthesise target pixels by compositing the source's colours along their rays (BehindTheScenes).

    The rays through target pixels ``uv [B, R, 2]`` carry samples at camera-frame depths ``sample_depth``
    with compositing weights ``weights`` (``[B, R, S]`` each); every sample is projected into the source
    and the source ``[B, C, Hs, Ws]`` sampled there (bilinear, border padding). Returns per ray the
    weighted mean ``[B, C, R]`` over the samples in view (positive depth in both cameras, inside the
    source) and validity ``[B, 1, R]``: those samples hold at least ``min_weight`` of the ray's weight.
    """
    batch, rays, samples = sample_depth.shape
    pixels = uv[:, :, None, :].expand(-1, -1, samples, -1).reshape(batch, rays * samples, 2)
    points = transform_points(target_to_source, backproject(pixels, sample_depth.reshape(batch, -1), target_intrinsics))
    projection = project(points, source_intrinsics, min_depth)
    sampled = sample_pixels(source_image, projection.uv)  # values [B, C, R * S], valid [B, 1, R * S]
    in_view = sampled.valid[:, 0] & (projection.depth > min_depth) & (sample_depth.reshape(batch, -1) > min_depth)
    seen = weights * in_view.reshape(batch, rays, samples)  # [B, R, S]
    held = seen.sum(dim=-1)  # [B, R]
    values = (sampled.values.reshape(batch, -1, rays, samples) * seen[:, None]).sum(dim=-1)  # [B, C, R]
    return Masked(values=values / held.clamp(min=1e-6)[:, None], valid=(held >= min_weight)[:, None])


def forward_warp(
    source_image: Tensor,
    source_depth: Tensor,
    source_intrinsics: Tensor,
    target_intrinsics: Tensor,
    source_to_target: Tensor,
    target_size: tuple[int, int],
    softness: float = 0.01,
    min_weight: float = 0.1,
    min_depth: float = 1e-3,
    detach_occlusion: bool = False,
) -> Masked:
    """Splat the source image into the target view with a soft z-buffer, so the nearest surface wins.

    Every source pixel is moved to its projection in the target and spread bilinearly over the
    four neighbouring target pixels. Contributions to one target pixel are weighted by
    ``bilinear * exp(-max(z - z_front, 0) / (softness * z_front))`` where z_front is the nearest
    surface covering that pixel (``_front_depth``): surfaces a few ``softness`` (relative depth)
    behind the front fade out. Differentiable in the image and the depth (z_front is a constant).
    ``detach_occlusion`` also holds the occlusion weight constant, so depth gets gradients only
    through where the splats land: the soft z-buffer's gradient pushes the front surface back
    although moving it moves z_front too and the image does not change.

    source_image ``[B, C, H, W]``, source_depth ``[B, 1, H, W]``, intrinsics ``[B, 3, 3]``,
    source_to_target ``[B, 4, 4]``. Returns the image ``[B, C, Ht, Wt]`` and validity
    ``[B, 1, Ht, Wt]``: target pixels that received at least ``min_weight`` splat weight.
    """
    batch, channels, height, width = source_image.shape
    target_height, target_width = target_size
    points = transform_points(source_to_target, _pixels_to_points(source_depth, source_intrinsics))  # [B, N, 3]
    projection = project(points, target_intrinsics, min_depth)
    usable = (projection.depth > min_depth) & (source_depth.reshape(batch, -1) > min_depth)  # [B, N]

    offsets = torch.tensor(_CORNER_OFFSETS, dtype=projection.uv.dtype, device=projection.uv.device)  # [4, 2]
    corners = projection.uv.detach().floor()[:, :, None] + offsets  # [B, N, 4, 2]
    bilinear = (1 - (projection.uv[:, :, None] - corners).abs()).prod(dim=-1)  # [B, N, 4]
    u, v = corners[..., 0], corners[..., 1]
    keep = usable[..., None] & (bilinear > 0) & (u >= 0) & (u <= target_width - 1) & (v >= 0) & (v <= target_height - 1)

    # Dense over all 4N contributions (no boolean indexing: no host sync, static shapes);
    # dropped ones get index 0, weight 0 and a finite stand-in depth so no NaN reaches autograd.
    batch_index = torch.arange(batch, device=source_image.device)[:, None, None]  # [B, 1, 1]
    flat_index = (batch_index * target_height + v.long().clamp(0, target_height - 1)) * target_width
    flat_index = (flat_index + u.long().clamp(0, target_width - 1)).reshape(-1)  # [4BN]
    keep = keep.reshape(-1)
    depth = torch.where(keep, projection.depth[..., None].expand_as(bilinear).reshape(-1), 1.0)  # [4BN]
    bilinear = bilinear.reshape(-1)
    colours = source_image.reshape(batch, channels, -1).transpose(1, 2).float()[:, :, None].expand(-1, -1, 4, -1)

    num_targets = batch * target_height * target_width
    front = _front_depth(flat_index, depth.detach(), bilinear.detach(), keep, num_targets)  # [4BN]
    occlusion = torch.exp(-(depth - front).clamp(min=0) / (softness * front))
    if detach_occlusion:
        occlusion = occlusion.detach()
    weight = torch.where(keep, bilinear * occlusion, 0.0)  # [4BN]
    total = torch.zeros(num_targets, dtype=weight.dtype, device=weight.device).index_add(0, flat_index, weight)
    summed = torch.zeros(num_targets, channels, dtype=colours.dtype, device=colours.device)
    summed = summed.index_add(0, flat_index, weight[:, None] * colours.reshape(-1, channels))  # [B*Ht*Wt, C]
    image = summed / total.clamp(min=1e-8)[:, None]
    image = image.reshape(batch, target_height, target_width, channels).permute(0, 3, 1, 2).to(source_image.dtype)
    valid = (total >= min_weight).reshape(batch, 1, target_height, target_width)
    return Masked(values=image, valid=valid)
