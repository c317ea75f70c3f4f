"""Training-time augmentations of a window, set in the dataset config: colour jitter and horizontal flip.

Both act on a whole window at once, so the frames and cameras of one sample stay consistent (the
photometric loss compares them): one jitter draw for every image, and a flip mirrors every image,
the geometry and the labels together. A flip mirrors the world about camera 0's y-z plane at t0:
each camera frame is mirrored in x (S = diag(-1, 1, 1)), the principal point moves to
``W - 1 - cx`` (pixel centres at integers), and the rig and ego poses are conjugated so that
camera 0 at t0 keeps its pose; BEV columns (lateral x of camera 0) are reversed, which is the
mirror x -> -x for a raster centred on the camera (the label rasters' convention here).
"""

from __future__ import annotations

from dataclasses import replace

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor

from letsmap.data.batch import Sample

_MIRROR_X = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64))  # S in homogeneous form


class ColourJitterConfig(BaseModel):
    """Factor ranges drawn uniformly per window (1, 1 = off), applied in a random order as SkyEye does."""

    model_config = ConfigDict(extra="forbid")

    brightness: tuple[float, float] = (1.0, 1.0)
    contrast: tuple[float, float] = (1.0, 1.0)
    saturation: tuple[float, float] = (1.0, 1.0)


class AugmentConfig(BaseModel):
    """Augmentations of training windows (evaluation never augments); the defaults change nothing."""

    model_config = ConfigDict(extra="forbid")

    colour_jitter: ColourJitterConfig = Field(default_factory=ColourJitterConfig)
    horizontal_flip: float = Field(0.0, ge=0, le=1, description="probability of mirroring a window")

    @property
    def active(self) -> bool:
        jitter = self.colour_jitter
        return self.horizontal_flip > 0 or any(r != (1.0, 1.0) for r in (jitter.brightness, jitter.contrast,
                                                                            jitter.saturation))


def augment_window(sample: Sample, config: AugmentConfig, generator: torch.Generator) -> Sample:
    """``sample`` jittered and possibly flipped, with draws from ``generator`` only."""
    sample = replace(sample, images=jitter_colours(sample.images, config.colour_jitter, generator))
    if torch.rand((), generator=generator).item() < config.horizontal_flip:
        sample = flip_horizontally(sample)
    return sample


def _grey(images: Tensor) -> Tensor:
    """ITU-R 601 luma ``[..., 1, H, W]`` of RGB ``[..., 3, H, W]``."""
    weights = torch.tensor([0.299, 0.587, 0.114], dtype=images.dtype).view(3, 1, 1)
    return (images * weights).sum(dim=-3, keepdim=True)


def jitter_colours(images: Tensor, config: ColourJitterConfig, generator: torch.Generator) -> Tensor:
    """Images ``[..., 3, H, W]`` in [0, 1] with one brightness / contrast / saturation draw for all."""
    factors = {
        name: low + (high - low) * torch.rand((), generator=generator).item()
        for name, (low, high) in (("brightness", config.brightness), ("contrast", config.contrast),
                                  ("saturation", config.saturation))
    }  # fmt: skip
    for index in torch.randperm(3, generator=generator).tolist():
        name = ("brightness", "contrast", "saturation")[index]
        factor = factors[name]
        if factor == 1.0:
            continue
        if name == "brightness":
            blend = torch.zeros_like(images)
        elif name == "contrast":  # towards each image's mean grey level
            blend = _grey(images).mean(dim=(-3, -2, -1), keepdim=True).expand_as(images)
        else:
            blend = _grey(images).expand_as(images)
        images = (factor * images + (1.0 - factor) * blend).clamp(0.0, 1.0)
    return images


def flip_horizontally(sample: Sample) -> Sample:
    """The mirrored window (see the module docstring); camera 0's extrinsics and t0 pose are unchanged."""
    width = sample.images.shape[-1]
    intrinsics = sample.intrinsics.clone()
    intrinsics[:, 0, 2] = width - 1 - intrinsics[:, 0, 2]
    cam_to_ego = sample.cam_to_ego.to(torch.float64)  # [C, 4, 4]
    mirror_ego = cam_to_ego[0] @ _MIRROR_X @ torch.linalg.inv(cam_to_ego[0])  # R: camera 0's mirror in the ego frame
    first = sample.ego_poses[0, 0]  # camera 0 at t0
    mirror_world = first @ mirror_ego @ torch.linalg.inv(first)  # camera 0's mirror at t0, in the world
    return replace(
        sample,
        images=sample.images.flip(-1),  # [T, C, 3, H, W]
        intrinsics=intrinsics,
        cam_to_ego=(mirror_ego @ cam_to_ego @ _MIRROR_X).to(sample.cam_to_ego.dtype),
        ego_poses=mirror_world @ sample.ego_poses @ mirror_ego,  # [T, C, 4, 4]
        bev=None if sample.bev is None else sample.bev.flip(-1),  # [rows, cols]: columns are lateral
        depth=None if sample.depth is None else sample.depth.flip(-1),
        fv_semantics=None if sample.fv_semantics is None else sample.fv_semantics.flip(-1),
        bev_visibility=None if sample.bev_visibility is None else sample.bev_visibility.flip(-1),
        fv_window=None if sample.fv_window is None else sample.fv_window.flip(-1),
    )
