"""Contracts between the parts of the LetsMap model and the named tensors they exchange.

A plugin factory in the ``adapter``, ``field``, ``lifting`` and ``head`` slots takes its config
and returns a *part builder*: a callable that receives what the part must know about its
neighbours (input channels and strides, the voxel grid) and returns the ``nn.Module``. So a
recipe never repeats a backbone's channel count, and ``build_model`` wires the parts in order.
Pretext factories return a ``PretextTask`` directly: it reads everything from the model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from torch import Tensor, nn

from letsmap.geometry.voxels import VoxelGridSpec

if TYPE_CHECKING:
    from letsmap.data.batch import Batch
    from letsmap.model import LetsMapModel


# --- named tensors ------------------------------------------------------------------------------


@dataclass
class FeatureMap:
    """An adapter's output: one feature map of the reference image and which positions it saw."""

    features: Tensor  # [N, C, h, w] at ``stride`` pixels per cell
    stride: int
    visible: Tensor | None = None  # [N, 1, h, w] bool, False where the input image was masked; None = all seen


@dataclass
class RayDepth:
    """Depth rendered along camera rays through given pixels of camera 0 at t0."""

    uv: Tensor  # [B, R, 2] pixel centres of the rays
    depth: Tensor  # [B, R] expected camera-frame z (metres)
    opacity: Tensor  # [B, R] accumulated opacity in [0, 1]


@dataclass
class VoxelFeatures:
    """Features in the voxel grid of camera 0 at t0, layout ``[B, F, Y, Z, X]`` (see geometry.voxels)."""

    features: Tensor  # [B, F, Y, Z, X]
    valid: Tensor  # [B, 1, Y, Z, X] bool: the voxel centre projects into the image in front of the camera
    density: Tensor | None = None  # [B, 1, Y, Z, X] sigma from the geometric pathway, None without one
    visible: Tensor | None = None  # [B, 1, Y, Z, X] in [0, 1]: share of the voxel's projection left unmasked


@dataclass
class Reconstruction:
    """RGB images predicted from the voxel grid seen by camera 0 at each timestep."""

    images: Tensor  # [B, T, 3, H, W] in the head's output space (per-patch normalised pixels for T-MAE)
    covered: Tensor  # [B, T, 1, H, W] bool: the pixel's ray passes through valid voxels of V_0


@dataclass
class BevPrediction:
    """Semantic BEV logits in the BEV convention: row 0 farthest forward, columns left to right."""

    logits: Tensor  # [B, K, rows, cols]


@dataclass
class PretextOutput:
    """One pretext task's result: the scalar loss, scalar logs and pictures for the engine."""

    loss: Tensor  # [] scalar
    logs: dict[str, float] = field(default_factory=dict)
    visuals: dict[str, Tensor] = field(default_factory=dict)  # e.g. "reconstruction" [B, 3, H, W] in [0, 1]


# --- what part builders receive -------------------------------------------------------------------


@dataclass(frozen=True)
class FeatureSpec:
    """Multi-scale inputs of an adapter: one stride and one channel count per backbone map."""

    strides: tuple[int, ...]
    channels: tuple[int, ...]


@dataclass(frozen=True)
class HeadInputs:
    """What a head is built for: the voxel feature width, the image-feature stride and the grid."""

    channels: int
    stride: int
    grid: VoxelGridSpec


# --- the modules each slot provides ------------------------------------------------------------------


class Adapter(nn.Module, ABC):
    """Pathway adapter: the backbone's multi-scale maps -> one feature map at ``out_stride``.

    An adapter that accepts masks also has ``mask_token`` ``[1, C, 1, 1]``: the common token [M]
    it writes at masked positions, which the model also writes into masked voxels.
    """

    out_channels: int
    out_stride: int

    @abstractmethod
    def forward(self, features: list[Tensor], mask: Tensor | None = None) -> FeatureMap:
        """``features``: maps ``[N, C_i, H/s_i, W/s_i]``; ``mask`` ``[N, H/g, W/g]`` bool, True = masked."""


class DensityField(nn.Module, ABC):
    """Image-conditioned density: camera-frame points -> volumetric density sigma >= 0.

    ``near``/``far`` (metres along the ray), ``samples_per_ray`` and their ``spacing`` ("disparity",
    "depth" or "log", see ``geometry.rays.sample_along_rays``) say where depth is rendered.
    """

    near: float
    far: float
    samples_per_ray: int
    spacing: str = "disparity"

    @abstractmethod
    def forward(self, features: FeatureMap, points: Tensor, intrinsics: Tensor, image_size: tuple[int, int]) -> Tensor:
        """``points`` ``[B, N, 3]`` in the reference camera, ``intrinsics`` ``[B, 3, 3]`` -> sigma ``[B, N]``."""

    def along_rays(
        self,
        features: FeatureMap,
        directions: Tensor,
        distances: Tensor,
        intrinsics: Tensor,
        image_size: tuple[int, int],
    ) -> Tensor:
        """sigma ``[B, R, S]`` at ``distances [B, R, S]`` along unit camera rays ``directions [B, R, 3]``.

        The same as ``forward`` at the points; a field may override it to share work between the
        samples of a ray (they all project to the same pixel).
        """
        points = directions[..., None, :] * distances[..., None]  # [B, R, S, 3]
        return self(features, points.flatten(1, 2), intrinsics, image_size).reshape(distances.shape)


class Lifting(nn.Module, ABC):
    """2D features (+ density) -> voxel features in the grid of the reference camera."""

    out_channels: int

    @abstractmethod
    def forward(
        self,
        features: FeatureMap,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        grid: VoxelGridSpec,
        density: Tensor | None,
    ) -> VoxelFeatures:
        """``intrinsics`` ``[B, 3, 3]`` of the full image; ``density`` ``[B, 1, Y, Z, X]`` or None."""


class PretextTask(nn.Module, ABC):
    """A training objective over the whole model; the engine sums ``weight[kind] * loss``."""

    kind: str

    @abstractmethod
    def forward(self, model: LetsMapModel, batch: Batch) -> PretextOutput:
        """Loss, logs and visuals of one batch."""

    def problems(self, model: LetsMapModel) -> list[str]:
        """Why this task cannot run on ``model`` (asked before training, on the meta-device model); none here."""
        return []


AdapterBuilder = Callable[[FeatureSpec], Adapter]
FieldBuilder = Callable[[int], DensityField]  # input: the geometric adapter's channels
LiftingBuilder = Callable[[int], Lifting]  # input: the lifted features' channels
HeadBuilder = Callable[[HeadInputs], nn.Module]
