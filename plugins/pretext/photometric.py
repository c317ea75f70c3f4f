"""Photometric pretext of the geometric pathway: view synthesis with the rendered depth of camera 0 at t0.

Per step, ``num_patches`` random ``patch_size`` squares of the reference image I_0 (camera 0, t0)
are rendered: only those rays go through the field, which bounds memory at any image size. Their
depth D is written into an otherwise empty depth map (0 = no depth), and every other image of the
window (other cameras, other timesteps), a *source* s, is related to I_0 by the relative pose
T_{0->s} = inv(pose_s) @ pose_0:

- inverse warping: sample I_s at K_s T_{0->s} D K_0^-1 p and compare with I_0(p);
- forward warping: splat the rendered pixels of I_0 into view s (soft z-buffer) and compare with
  I_s where the splat landed; the residual is read back at each rendered pixel's projection, so it
  is indexed by the pixels of I_0 too.

For each of the two, the per-pixel error is the minimum over the sources (occlusion, pixels out of
view); pixels that no source sees are dropped. The error is L1 (the paper); ``ssim_weight`` > 0
mixes in (1 - SSIM) / 2 on 3x3 windows (monodepth2 uses 0.85), and ``auto_mask`` drops pixels
whose unwarped source already matches better than any warp (static scenes, ego standing still).
``smoothness_weight`` > 0 adds the edge-aware smoothness of mean-normalised inverse depth inside
each patch (monodepth2): textureless surfaces (road, walls) get depth from their edges.
``distortion_weight`` > 0 adds mip-NeRF 360's distortion of each ray's rendering weights (in log depth):
the photometric loss only sees where a ray ends on average, the distortion pulls its weight into one
short interval, a surface instead of a haze spread over metres that the lifting then copies features into.
``blur_sigmas`` averages the loss over Gaussian-blurred copies of the window (a scale pyramid at
full resolution): bilinear sampling only sees one pixel around a warp, blur widens that reach.

``render = "colour"`` synthesises the inverse warp as BehindTheScenes does instead of from the rendered
depth (the paper): every sample of a ray is projected into the source and the source's colours there are
composited with the rendering weights. The expected depth alone leaves the spread of the weights free (a
density smeared over metres renders the same depth); compositing blends the colours of every depth it
spreads over, so a smeared density costs loss where texture changes along the ray. A ray whose in-view
samples hold less than half its weight is dropped for that source.

Forward warping is off by default: with the soft z-buffer's front depth held constant, the
front-most splat of a pixel is pushed away from the camera by a gradient that does not match any
real change of the loss, and a free depth map optimised with it drifts far from the truth
(docs/results/depth_study.md). ``forward_occlusion = "detached"`` stops that gradient (the splat's
position still trains the depth); ``"soft"`` keeps the original z-buffer gradient.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor

from letsmap.api import (
    Batch,
    ModelOutputs,
    PluginSpec,
    PretextOutput,
    PretextTask,
    Requires,
    backproject,
    composite_warp,
    forward_warp,
    hookimpl,
    inverse_warp,
    pixel_grid,
    project,
    relative_pose,
    sample_patches,
    sample_pixels,
    spec,
    transform_points,
)


class PhotometricConfig(BaseModel):
    """64 patches of 8x8 = 4096 rays per image, as BehindTheScenes."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["photometric"] = "photometric"
    num_patches: int = Field(64, ge=1)
    patch_size: int = Field(8, ge=1)
    inverse: bool = True
    render: Literal["depth", "colour"] = "depth"  # inverse warp from the rendered depth (the paper) or composited
    # colours sampled at every ray sample (BehindTheScenes), see the module docstring
    forward: bool = False  # the paper uses both; see the module docstring for why it is off here
    forward_occlusion: Literal["soft", "detached"] = "detached"
    ssim_weight: float = Field(0.0, ge=0, le=1)  # 0 = L1 only (the paper)
    smoothness_weight: float = Field(0.0, ge=0)  # monodepth2: 1e-3
    distortion_weight: float = Field(0.0, ge=0)  # 0 = none (the paper); mip-NeRF 360: 0.01
    blur_sigmas: list[float] = Field(default_factory=lambda: [0.0], min_length=1)  # px; [0] = one scale (the paper)
    auto_mask: bool = False
    splat_softness: float = Field(0.01, gt=0)

    @model_validator(mode="after")
    def _some_warp(self) -> PhotometricConfig:
        if not (self.inverse or self.forward):
            raise ValueError("photometric: enable at least one of inverse and forward warping")
        return self


def ssim_distance(a: Tensor, b: Tensor) -> Tensor:
    """(1 - SSIM) / 2 on 3x3 windows, ``[B, C, H, W]`` -> ``[B, C, H, W]`` in [0, 1]."""
    c1, c2 = 0.01**2, 0.03**2
    a, b = F.pad(a, (1, 1, 1, 1), mode="reflect"), F.pad(b, (1, 1, 1, 1), mode="reflect")
    mu_a, mu_b = F.avg_pool2d(a, 3, 1), F.avg_pool2d(b, 3, 1)
    var_a = F.avg_pool2d(a * a, 3, 1) - mu_a**2
    var_b = F.avg_pool2d(b * b, 3, 1) - mu_b**2
    cov = F.avg_pool2d(a * b, 3, 1) - mu_a * mu_b
    ssim = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
    return ((1 - ssim) / 2).clamp(0, 1)


def gaussian_blur(images: Tensor, sigma: float) -> Tensor:
    """Separable Gaussian blur of ``images [..., C, H, W]`` (replicated borders); sigma 0 returns them as they are."""
    if sigma == 0:
        return images
    radius = max(1, round(3 * sigma))
    offsets = torch.arange(-radius, radius + 1, dtype=images.dtype, device=images.device)
    kernel = torch.exp(-(offsets**2) / (2 * sigma**2))
    kernel = kernel / kernel.sum()
    flat = images.reshape(-1, 1, *images.shape[-2:])  # [N * C, 1, H, W]
    flat = F.conv2d(F.pad(flat, (radius, radius, 0, 0), mode="replicate"), kernel.view(1, 1, 1, -1))
    flat = F.conv2d(F.pad(flat, (0, 0, radius, radius), mode="replicate"), kernel.view(1, 1, -1, 1))
    return flat.reshape(images.shape)


def whole_windows(rendered: Tensor) -> Tensor:
    """Rendered pixels ``[B, 1, H, W]`` whose whole 3x3 window is rendered: SSIM elsewhere mixes in
    pixels without depth (the border ring of each patch)."""
    return -F.max_pool2d(-rendered.float(), 3, stride=1, padding=1) > 0.5


def photometric_error(synthesised: Tensor, reference: Tensor, ssim_weight: float) -> Tensor:
    """Per-pixel error ``[B, 1, H, W]``: L1 mean over channels, optionally mixed with SSIM."""
    error = (synthesised - reference).abs().mean(dim=1, keepdim=True)
    if ssim_weight > 0:
        error = ssim_weight * ssim_distance(synthesised, reference).mean(1, keepdim=True) + (1 - ssim_weight) * error
    return error


def edge_aware_smoothness(depth: Tensor, colours: Tensor) -> Tensor:
    """Mean |grad| of mean-normalised inverse depth, damped by exp(-|grad image|), over patches.

    ``depth [B, P, p, p]`` and ``colours [B, P, p, p, 3]`` of square patches (monodepth2's term).
    """
    disparity = 1 / depth.clamp(min=1e-3)
    disparity = disparity / disparity.mean(dim=(-2, -1), keepdim=True).clamp(min=1e-6)
    grad_x = (disparity[..., :, 1:] - disparity[..., :, :-1]).abs()
    grad_y = (disparity[..., 1:, :] - disparity[..., :-1, :]).abs()
    edge_x = (colours[..., :, 1:, :] - colours[..., :, :-1, :]).abs().mean(-1)
    edge_y = (colours[..., 1:, :, :] - colours[..., :-1, :, :]).abs().mean(-1)
    return (grad_x * torch.exp(-edge_x)).mean() + (grad_y * torch.exp(-edge_y)).mean()


def rays_to_map(values: Tensor, uv: Tensor, height: int, width: int) -> Tensor:
    """Per-ray values ``[B, C, R]`` written at their pixels ``uv [B, R, 2]`` of an otherwise zero map
    ``[B, C, H, W]``."""
    batch_size, channels, _ = values.shape
    index = (uv[..., 1].long() * width + uv[..., 0].long())[:, None].expand(-1, channels, -1)  # [B, C, R]
    empty = torch.zeros(batch_size, channels, height * width, dtype=values.dtype, device=values.device)
    return empty.scatter(2, index, values).reshape(batch_size, channels, height, width)


def weight_distortion(weights: Tensor, sample_depth: Tensor) -> Tensor:
    """mip-NeRF 360's distortion, mean over rays: sum_ij w_i w_j |s_i - s_j| + 1/3 sum_i w_i^2 delta_i for the
    weights ``[B, R, S]`` at sample depths ``[B, R, S]``, s = log depth (a ray's depth and distance differ by a
    factor, which log turns into a shift), delta_i the gap to the next sample. 0 for all weight on one sample of
    no width; it grows with the spread of the weight along the ray."""
    s = sample_depth.clamp(min=1e-3).log()
    gaps = s[..., 1:] - s[..., :-1]
    delta = torch.cat([gaps, gaps[..., -1:]], dim=-1)  # [B, R, S]
    spread = (weights[..., :, None] * weights[..., None, :] * (s[..., :, None] - s[..., None, :]).abs()).sum((-2, -1))
    return (spread + (weights**2 * delta).sum(-1) / 3).mean()


def min_over_views(errors: list[Tensor], valids: list[Tensor]) -> tuple[Tensor, Tensor]:
    """Pixelwise minimum over the views where valid: error ``[B, 1, H, W]``, any-valid ``[B, 1, H, W]``."""
    stacked = torch.stack([e.masked_fill(~v, torch.inf) for e, v in zip(errors, valids, strict=True)])
    best = stacked.min(dim=0).values
    seen = torch.isfinite(best)
    return best.masked_fill(~seen, 0.0), seen


class PhotometricLoss(PretextTask):
    """Renders the rays of its patches with the forward's ``rays`` (the field on the geometric features)."""

    kind = "photometric"
    reads = frozenset({"geometry"})

    def __init__(self, config: PhotometricConfig) -> None:
        super().__init__()
        self.config = config

    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        batch_size, steps, cameras, height, width = batch.shape
        if steps * cameras < 2:
            raise ValueError("photometric: the window needs a second image (camera or timestep)")
        reference = batch.images[:, 0, 0]  # [B, 3, H, W]
        uv = sample_patches(batch_size, height, width, self.config.num_patches, self.config.patch_size)
        rays = outputs.rays.render(uv.to(reference.device))  # uv [B, R, 2]
        samples = (rays.sample_depth, rays.weights) if self.config.render == "colour" else None
        output = self.loss_from_depth(batch, rays.uv, rays.depth, samples)
        if self.config.smoothness_weight > 0:
            size = self.config.patch_size
            patches = (batch_size, self.config.num_patches, size, size)
            colours = sample_pixels(reference, uv, mode="nearest").values.transpose(1, 2).reshape(*patches, 3)
            smooth = edge_aware_smoothness(rays.depth.reshape(patches), colours)
            output.loss = output.loss + self.config.smoothness_weight * smooth
            output.logs["photometric_smoothness"] = smooth.item()
            output.logs["photometric"] = output.loss.item()
        if self.config.distortion_weight > 0:
            distortion = weight_distortion(rays.weights, rays.sample_depth)
            output.loss = output.loss + self.config.distortion_weight * distortion
            output.logs["photometric_distortion"] = distortion.item()
            output.logs["photometric"] = output.loss.item()
        return output

    def loss_from_depth(
        self, batch: Batch, uv: Tensor, depth: Tensor, samples: tuple[Tensor, Tensor] | None = None
    ) -> PretextOutput:
        """The loss for depths ``[B, R]`` of camera 0 at t0 at pixels ``uv [B, R, 2]`` (e.g. the true depth).

        With ``samples`` (each ray sample's depth and weight, ``[B, R, S]`` each) the inverse warp composites
        the sources' colours at the samples (``render = "colour"``); without, it samples them at ``depth``.
        The mean over the blur levels ``blur_sigmas`` (0 = the images as they are); logs of the first level.
        """
        outputs = [
            self._loss_at_scale(replace(batch, images=gaussian_blur(batch.images, sigma)), uv, depth, samples)
            for sigma in self.config.blur_sigmas
        ]
        if len(outputs) == 1:
            return outputs[0]
        loss = torch.stack([o.loss for o in outputs]).mean()
        logs = {**outputs[0].logs, "photometric": loss.item()}
        return PretextOutput(loss=loss, logs=logs, visuals=outputs[0].visuals)

    def _loss_at_scale(
        self, batch: Batch, uv: Tensor, depth: Tensor, samples: tuple[Tensor, Tensor] | None
    ) -> PretextOutput:
        config = self.config
        batch_size, steps, cameras, height, width = batch.shape
        reference = batch.images[:, 0, 0]
        depth_map = rays_to_map(depth[:, None], uv, height, width)  # [B, 1, H, W], 0 = no depth
        rendered = rays_to_map(torch.ones_like(depth, dtype=torch.bool)[:, None], uv, height, width)

        poses = batch.cam_to_world()  # [B, T, C, 4, 4] float64
        intrinsics = batch.intrinsics  # [B, C, 3, 3]
        inverse_errors, inverse_valid, forward_errors, forward_valid, identity_errors = [], [], [], [], []
        for t in range(steps):
            for c in range(cameras):
                if t == 0 and c == 0:
                    continue
                source = batch.images[:, t, c]
                to_source = relative_pose(poses[:, 0, 0], poses[:, t, c])  # [B, 4, 4]
                if config.inverse:
                    if samples is None:
                        warped = inverse_warp(source, depth_map, intrinsics[:, 0], intrinsics[:, c], to_source)
                        values, valid = warped.values, warped.valid
                    else:
                        along = composite_warp(source, uv, *samples, intrinsics[:, 0], intrinsics[:, c], to_source)
                        values = rays_to_map(along.values, uv, height, width)
                        valid = rays_to_map(along.valid, uv, height, width)
                    inverse_errors.append(photometric_error(values, reference, config.ssim_weight))
                    inverse_valid.append(valid & rendered)
                if config.forward:
                    error, valid = self._forward_error(
                        reference, source, depth_map, intrinsics[:, 0], intrinsics[:, c], to_source
                    )
                    forward_errors.append(error)
                    forward_valid.append(valid & rendered)
                if config.auto_mask:
                    identity_errors.append(photometric_error(source, reference, config.ssim_weight))

        keep = rendered if config.ssim_weight == 0 else whole_windows(rendered)
        if config.auto_mask:
            identity = torch.stack(identity_errors).min(dim=0).values  # [B, 1, H, W]
            best_warp = min_over_views(inverse_errors or forward_errors, inverse_valid or forward_valid)[0]
            keep = keep & (best_warp < identity)
        terms, logs = [], {}
        warps = (("inverse", inverse_errors, inverse_valid), ("forward", forward_errors, forward_valid))
        for name, errors, valids in warps:
            if not errors:
                continue
            error, seen = min_over_views(errors, valids)
            used = seen & keep
            term = (error * used).sum() / used.sum().clamp(min=1)
            terms.append(term)
            logs[f"photometric_{name}"] = term.item()
            logs[f"photometric_{name}_coverage"] = (used.sum() / rendered.sum().clamp(min=1)).item()
        loss = torch.stack(terms).sum()
        logs["photometric"] = loss.item()
        if batch.depth is not None:
            index = uv[..., 1].long() * width + uv[..., 0].long()  # [B, R]
            truth = batch.depth[:, 0, 0].reshape(batch_size, -1).gather(1, index)  # [B, R]
            known = truth > 0
            if known.any():
                logs["depth_abs_rel"] = ((depth - truth).abs() / truth.clamp(min=1e-6))[known].mean().item()
        return PretextOutput(loss=loss, logs=logs, visuals={"depth_patches": depth_map[:, 0].detach()})

    def _forward_error(
        self, reference: Tensor, source: Tensor, depth_map: Tensor, k_ref: Tensor, k_src: Tensor, to_source: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Splat I_0 into view s, compare with I_s, read the residual back at each reference pixel's projection."""
        batch_size, _, height, width = reference.shape
        splat = forward_warp(
            reference, depth_map, k_ref, k_src, to_source, (height, width), softness=self.config.splat_softness,
            detach_occlusion=self.config.forward_occlusion == "detached",
        )
        residual = photometric_error(splat.values, source, self.config.ssim_weight) * splat.valid  # [B, 1, H, W]
        uv = pixel_grid(height, width, device=reference.device).reshape(1, -1, 2)
        points = transform_points(to_source, backproject(uv, depth_map.reshape(batch_size, -1), k_ref))  # [B, HW, 3]
        projection = project(points, k_src)
        both = torch.cat([residual, splat.valid.to(residual.dtype)], dim=1)  # [B, 2, H, W]
        pulled = sample_pixels(both, projection.uv)  # values [B, 2, HW] (bilinear), valid [B, 1, HW]
        landed = (pulled.values[:, 1:] > 0.5) & pulled.valid & (projection.depth > 1e-3)[:, None]
        error = pulled.values[:, :1] / pulled.values[:, 1:].clamp(min=1e-6)
        return error.reshape(batch_size, 1, height, width), landed.reshape(batch_size, 1, height, width)


def build_photometric(config: PhotometricConfig) -> PhotometricLoss:
    return PhotometricLoss(config)


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [
        spec(
            PhotometricConfig,
            build_photometric,
            "photometric loss of inverse and forward warps with the rendered depth, min over views",
            requires=Requires(pathways=("geometric",), images=2),  # in finetuning too: it can keep depth there
        )
    ]
