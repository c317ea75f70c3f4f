"""Temporal masked autoencoding (T-MAE), the semantic pathway's pretext task.

1. A random mask hides ``mask_ratio`` of the non-overlapping ``mask_patch`` squares of I_0
   (camera 0, t0); the patch is a multiple of the backbone's mask granularity.
2. The model's forward (this task reads ``voxels`` and draws the mask) builds V_0 from the masked
   image's semantic features times the density of the unmasked image's geometric pathway; masked
   voxels hold the mask token [M].
3. For each timestep i, V_0 is seen from camera 0 at t_i: the rays of that camera (at the RGB
   head's feature stride) are sampled at ``collapse_samples`` depths, mapped into the t0 grid by
   T_{i->0} = inv(pose_0) @ pose_i and averaged over the valid voxels of V_0. That is the paper's
   warp V_{0->i} = T_{0->i} V_0 followed by the perspective collapse, done as one trilinear
   resampling instead of two. The RGB head turns the feature image into pixels.
   ``collapse = "mean"`` feeds the head the plain ray mean of V_0 = f * sigma, whose scale follows
   the density; the default ``density_normalised`` divides it by the ray mean of sigma, giving the
   density-weighted mean of the lifted features (mask-token voxels weigh 1). Its scale no longer
   depends on how peaked sigma is, which kept T-MAE learning while the photometric loss sharpened
   the density (the plain mean stalled on the test street).
4. L2 against per-patch normalised pixels (MAE's norm_pix: mean and variance over each
   ``mask_patch`` square, all channels; the paper), or against the pixels themselves
   (``target = "pixels"``), summed over timesteps (each a mean over its pixels). Normalising
   removes each patch's mean colour from the target; where a patch spans much of a small image
   (32 px of 64) that mean is most of what tells road from wall, and only texture is left to predict.

Which pixels are supervised: at t0 only the masked patches (the visible ones are the input), and
only where the pixel's ray meets a valid voxel of V_0 (a voxel inside the t0 view); at t_i > 0
every pixel whose ray meets a valid voxel of V_0: the rest of the future frame (what lies beyond
or outside the grid, or was outside the t0 view) carries no information the grid could hold.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor

from letsmap.api import (
    Batch,
    ModelOutputs,
    PluginSpec,
    PretextModel,
    PretextOutput,
    PretextTask,
    Reconstruction,
    Requires,
    VoxelFeatures,
    collapse_perspective,
    hookimpl,
    mask_to_pixels,
    relative_pose,
    resize_intrinsics,
    spec,
)


class TmaeConfig(BaseModel):
    """Paper: mask ratio 0.75, mask patch 28 px (2x2 ViT/14 patches), window of 4 timesteps."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["tmae"] = "tmae"
    mask_ratio: float = Field(0.75, ge=0, lt=1)
    mask_patch: int = Field(28, ge=1)
    target: Literal["patch_normalised", "pixels"] = "patch_normalised"  # the paper: normalised per mask patch
    timesteps: int | None = Field(None, ge=1)  # reconstruct t0..t_{n-1}; None = the whole window
    head: str = "rgb"
    collapse: Literal["density_normalised", "mean"] = "density_normalised"
    collapse_samples: int | None = Field(None, ge=2)  # depths per ray; None = 2 per voxel of forward extent
    ray_chunk: int = Field(16384, ge=1)
    norm_eps: float = Field(1e-6, gt=0)

    @model_validator(mode="after")
    def _something_to_reconstruct(self) -> TmaeConfig:
        """With nothing masked, t0 is no target: only later frames are, so one timestep reconstructs nothing."""
        if self.mask_ratio == 0 and self.timesteps == 1:
            raise ValueError("mask_ratio = 0 with timesteps = 1 reconstructs nothing (an unmasked t0 is no target): "
                             "set timesteps >= 2 (or leave it unset) or mask_ratio > 0")
        return self


def random_patch_mask(
    batch: int, height: int, width: int, patch: int, ratio: float, granularity: int, device: torch.device
) -> Tensor:
    """Mask ``[B, H/g, W/g]`` bool (True = masked) hiding ``hidden_count(ratio, P)`` of the P patches per image."""
    rows, cols = height // patch, width // patch
    count = rows * cols
    scores = torch.rand(batch, count, device=device)
    hidden = scores.argsort(dim=1)[:, : hidden_count(ratio, count)]  # [B, M]
    mask = torch.zeros(batch, count, dtype=torch.bool, device=device).scatter(1, hidden, True)
    cells = patch // granularity
    return mask.reshape(batch, rows, cols).repeat_interleave(cells, 1).repeat_interleave(cells, 2)


def hidden_count(ratio: float, patches: int) -> int:
    """How many of an image's ``patches`` mask patches a mask ratio hides."""
    return round(ratio * patches)


def patch_statistics(images: Tensor, patch: int, eps: float) -> tuple[Tensor, Tensor]:
    """Per-patch mean and std ``[N, 1, H, W]`` (each pixel gets its patch's values), over all channels."""
    mean = F.avg_pool2d(images.mean(1, keepdim=True), patch)
    mean_sq = F.avg_pool2d((images**2).mean(1, keepdim=True), patch)
    std = (mean_sq - mean**2).clamp(min=0).add(eps).sqrt()
    return _repeat_cells(mean, patch), _repeat_cells(std, patch)


def _repeat_cells(cells: Tensor, size: int) -> Tensor:
    """Each cell of ``[N, 1, h, w]`` repeated over a ``size`` square -> ``[N, 1, h * size, w * size]``."""
    return cells.repeat_interleave(size, -2).repeat_interleave(size, -1)


class TemporalMae(PretextTask):
    """Reads the forward's masked ``voxels``, the voxel grid and the RGB head."""

    kind = "tmae"
    reads = frozenset({"voxels"})

    def __init__(self, config: TmaeConfig) -> None:
        super().__init__()
        self.config = config

    def draw_mask(self, batch: Batch, granularity: int) -> Tensor:
        config = self.config
        batch_size, _, _, height, width = batch.shape
        problems = self._patch_problems(granularity) + self.image_problems((height, width))
        if problems:
            raise ValueError(f"tmae: {problems[0]}")
        return random_patch_mask(
            batch_size, height, width, config.mask_patch, config.mask_ratio, granularity, batch.images.device
        )

    def reconstruct(self, outputs: ModelOutputs, batch: Batch) -> Reconstruction:
        """Predicted (normalised) images of camera 0 at t0..t_{n-1} from the masked I_0's voxels."""
        config = self.config
        _, steps, _, height, width = batch.shape
        steps = min(steps, config.timesteps or steps)
        voxels = outputs.voxels
        head = outputs.head(config.head)
        stride = head.stride
        feature_size = (height // stride, width // stride)
        intrinsics = resize_intrinsics(batch.intrinsics[:, 0], (height, width), feature_size)
        grid = outputs.grid
        samples = config.collapse_samples or 2 * grid.nz
        depths = torch.linspace(grid.voxel_size / 2, grid.z_max, samples, device=voxels.features.device)
        poses = batch.cam_to_world()[:, :, 0]  # [B, T, 4, 4] camera 0
        valid = voxels.valid.to(voxels.features.dtype)
        volume = torch.cat([voxels.features, self._collapse_weight(voxels) * valid], dim=1)  # [B, F + 1, Y, Z, X]
        images, covered = [], []
        for t in range(steps):
            collapsed = collapse_perspective(
                volume,
                grid,
                intrinsics,
                relative_pose(poses[:, t], poses[:, 0]),
                feature_size,
                depths,
                weights=valid,
                chunk_size=config.ray_chunk,
            )  # values [B, F + 1, h, w] means over the valid voxels along each ray, valid [B, 1, h, w]
            features = collapsed.values[:, :-1] / collapsed.values[:, -1:].clamp(min=1e-6)
            images.append(head(features, (height, width)))
            covered.append(F.interpolate(collapsed.valid.float(), size=(height, width), mode="nearest") > 0.5)
        return Reconstruction(images=torch.stack(images, 1), covered=torch.stack(covered, 1))

    def _collapse_weight(self, voxels: VoxelFeatures) -> Tensor:
        """Per-voxel weight ``[B, 1, Y, Z, X]`` the ray mean of V_0 is divided by (see ``collapse``)."""
        if self.config.collapse == "mean" or voxels.density is None:
            return torch.ones_like(voxels.valid, dtype=voxels.features.dtype)
        if voxels.visible is None:
            return voxels.density
        return voxels.density * voxels.visible + (1 - voxels.visible)  # a mask-token voxel weighs 1

    def problems(self, model: PretextModel) -> list[str]:
        return self._patch_problems(model.mask_granularity)

    def image_problems(self, size: tuple[int, int]) -> list[str]:
        """The mask patches must tile the image, and a mask ratio above 0 must hide at least one of them."""
        height, width = size
        patch, ratio = self.config.mask_patch, self.config.mask_ratio
        if height % patch or width % patch:
            return [f"image size {height}x{width} must be a multiple of mask_patch {patch}"]
        patches = (height // patch) * (width // patch)
        if ratio > 0 and hidden_count(ratio, patches) == 0:
            return [f"mask_ratio {ratio} hides none of the {patches} mask patches of a {height}x{width} image "
                    f"(mask_patch {patch}): raise it above {1 / (2 * patches):.3g}, or set 0 to mask nothing"]
        return []

    def _patch_problems(self, granularity: int) -> list[str]:
        patch = self.config.mask_patch
        if patch % granularity:
            return [f"mask_patch {patch} must be a multiple of the backbone's mask granularity {granularity}"]
        return []

    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        if outputs.mask is None:
            raise ValueError("tmae: the model's outputs are not of a masked image (run it through run_pretexts)")
        reconstruction = self.reconstruct(outputs, batch)
        masked_pixels = mask_to_pixels(outputs.mask, batch.shape[-1] // outputs.mask.shape[-1])  # [B, 1, H, W]
        terms, logs = [], {}
        for t in range(reconstruction.images.shape[1]):
            error = ((reconstruction.images[:, t] - self.target_of(batch.images[:, t, 0])) ** 2).mean(1, keepdim=True)
            supervised = reconstruction.covered[:, t] & (masked_pixels if t == 0 else True)
            if supervised.any():
                term = (error * supervised).sum() / supervised.sum()
                terms.append(term)
                logs[f"rgb_t{t}"] = term.item()
            logs[f"rgb_t{t}_supervised"] = supervised.float().mean().item()
        if not terms:
            raise ValueError("tmae: no pixel is supervised (no masked patch at t0 and no ray meets the grid)")
        loss = torch.stack(terms).sum()
        logs["rgb"] = loss.item()
        first = batch.images[:, 0, 0]
        visuals = {
            "masked_input": (first * ~masked_pixels).detach(),
            "reconstruction": self.pixels_of(reconstruction.images[:, 0], first).clamp(0, 1).detach(),
        }
        last = reconstruction.images.shape[1] - 1
        if last > 0:  # the latest frame rendered from t0's voxels: supervised wherever a ray meets the grid
            frame = batch.images[:, last, 0]
            visuals[f"t{last}"] = frame.detach()
            drawn = self.pixels_of(reconstruction.images[:, last], frame)
            visuals[f"t{last}_reconstruction"] = drawn.clamp(0, 1).detach()
        return PretextOutput(loss=loss, logs=logs, visuals=visuals)

    def target_of(self, images: Tensor) -> Tensor:
        """The reconstruction target of images ``[B, 3, H, W]`` (``target``)."""
        if self.config.target == "pixels":
            return images
        mean, std = patch_statistics(images, self.config.mask_patch, self.config.norm_eps)
        return (images - mean) / std

    def pixels_of(self, predicted: Tensor, images: Tensor) -> Tensor:
        """A predicted target ``[B, 3, H, W]`` as pixels, with the patch statistics of the true ``images``."""
        if self.config.target == "pixels":
            return predicted
        mean, std = patch_statistics(images, self.config.mask_patch, self.config.norm_eps)
        return predicted * std + mean


def build_tmae(config: TmaeConfig) -> TemporalMae:
    return TemporalMae(config)


def tmae_requires(config: TmaeConfig) -> Requires:
    """T-MAE masks I_0 in the semantic pathway and reconstructs it through the head it names."""
    return Requires(pathways=("semantic",), heads={config.head: "rgb"}, stage="pretrain", masking=True,
                    timesteps=2 if config.mask_ratio == 0 else 1)  # unmasked t0: only later frames to reconstruct


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return [
        spec(
            TmaeConfig,
            build_tmae,
            "temporal masked autoencoding: masked I_0 -> voxel grid -> RGB of t0..t_n",
            requires=tmae_requires,
        )
    ]
