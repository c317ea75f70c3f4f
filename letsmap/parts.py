"""Contracts between the parts of the LetsMap model and the named tensors they exchange.

A plugin factory in the ``adapter``, ``field``, ``lifting`` and ``head`` slots takes its config
and returns a *part builder*: a callable that receives what the part must know about its
neighbours (input channels and strides, the voxel grid) and returns the ``nn.Module``. So a
recipe never repeats a backbone's channel count, and ``build_model`` wires the parts in order.

Pretext factories return a ``PretextTask`` directly. A task never calls into the model: it
declares the named outputs it reads (``reads``) and, if it masks, draws the step's image mask;
``run_pretexts`` then runs the model once (``PretextModel``: backbone once unmasked and once
masked, each adapter once) and hands every task the same ``ModelOutputs``. The outputs carry the
modules a task must apply itself: the density field bound to the geometric features
(``RayRenderer``, for the rays the task picks) and the heads (e.g. T-MAE's RGB head per timestep).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

from torch import Tensor, nn

from letsmap.geometry.rays import ray_points
from letsmap.geometry.rendering import expected_depth, opacity, render_samples
from letsmap.geometry.voxels import VoxelGridSpec

if TYPE_CHECKING:
    from letsmap.data.batch import Batch

ModelOutput = Literal["geometry", "voxels"]  # what a pretext task may ask of the model's forward
MODEL_OUTPUTS: frozenset[ModelOutput] = frozenset({"geometry", "voxels"})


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
    sample_depth: Tensor  # [B, R, S] camera-frame z of each sample along the ray
    weights: Tensor  # [B, R, S] each sample's compositing weight (depth = sum of weights * sample_depth)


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

    images: Tensor  # [B, T, 3, H, W] in the head's output space (T-MAE: its target, by default norm_pix)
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


@dataclass
class RayRenderer:
    """The density field on one forward's geometric features: depth along any rays of camera 0 at t0."""

    field: DensityField
    features: FeatureMap
    intrinsics: Tensor  # [B, 3, 3] of the full image
    image_size: tuple[int, int]
    stratified: bool  # jittered sample distances (the model was training) or bin centres
    chunk: int  # rays rendered at a time

    def render(self, uv: Tensor) -> RayDepth:
        """Volume-render the rays through pixels ``uv [B, R, 2]``."""
        field = self.field

        def density(directions: Tensor, distances: Tensor) -> Tensor:  # [B, r, 3], [B, r, S] -> [B, r, S]
            return field.along_rays(self.features, directions, distances, self.intrinsics, self.image_size)

        sample_depth, weights = render_samples(
            density, uv, self.intrinsics, field.near, field.far, field.samples_per_ray, field.spacing,
            stratified=self.stratified, chunk_size=self.chunk,
        )
        return RayDepth(uv=uv, depth=expected_depth(weights, sample_depth), opacity=opacity(weights),
                        sample_depth=sample_depth, weights=weights)


@dataclass
class ModelOutputs:
    """One model forward over camera 0 at t0: the outputs the step's tasks asked for (``ModelOutput``).

    What was not asked for, or what the model has no part for, is None.
    """

    geometry: FeatureMap | None = None  # the geometric adapter on the unmasked image
    rays: RayRenderer | None = None  # the density field on ``geometry``
    voxels: VoxelFeatures | None = None  # V_0; with ``mask``, from the masked image, masked voxels hold [M]
    mask: Tensor | None = None  # [B, H/g, W/g] bool, True = masked
    grid: VoxelGridSpec | None = None
    heads: Mapping[str, nn.Module] = field(default_factory=dict)

    def head(self, name: str) -> nn.Module:
        return named_head(self.heads, name)


def named_head(heads: Mapping[str, nn.Module], name: str) -> nn.Module:
    """``heads[name]``, or an error listing the heads the recipe defines."""
    if name not in heads:
        raise KeyError(f"the recipe defines no head '{name}' (model.heads has: {', '.join(heads) or 'none'})")
    return heads[name]


# --- what part builders receive -------------------------------------------------------------------


@dataclass(frozen=True)
class FeatureSpec:
    """Multi-scale inputs of an adapter: one stride and one channel count per backbone map."""

    strides: tuple[int, ...]
    channels: tuple[int, ...]


@dataclass(frozen=True)
class HeadInputs:
    """What a head is built for: the voxel feature width, the image-feature stride, the grid, and whether a geometric
    pathway's density comes with the voxels (``VoxelFeatures.density``, where the lifting passes it on)."""

    channels: int
    stride: int
    grid: VoxelGridSpec
    density: bool = False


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
        points = ray_points(directions, distances)  # [B, R, S, 3]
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


class PretextModel(Protocol):
    """What a pretext task sees of the model: one forward with named outputs, and its mask cell size."""

    mask_granularity: int  # image masks are [B, H/g, W/g]

    def __call__(
        self, batch: Batch, mask: Tensor | None = None, wanted: Collection[ModelOutput] = MODEL_OUTPUTS
    ) -> ModelOutputs: ...


class PretextTask(nn.Module, ABC):
    """A training objective on the model's outputs; the engine sums ``weight[kind] * loss``."""

    kind: str
    reads: frozenset[ModelOutput] = frozenset()  # the ModelOutputs fields it reads

    def draw_mask(self, batch: Batch, granularity: int) -> Tensor | None:
        """The image mask ``[B, H/g, W/g]`` of this step when the task masks (at most one task of a stage does)."""
        return None

    @abstractmethod
    def forward(self, outputs: ModelOutputs, batch: Batch) -> PretextOutput:
        """Loss, logs and visuals of one batch from the model's outputs on it."""

    def problems(self, model: PretextModel) -> list[str]:
        """Why this task cannot run on ``model`` (asked before training, on the meta-device model); none here."""
        return []

    def image_problems(self, size: tuple[int, int]) -> list[str]:
        """Why this task cannot run on images of ``size`` (height, width), asked before training with a stage's
        first window; none here."""
        return []


def run_pretexts(model: PretextModel, tasks: Sequence[PretextTask], batch: Batch) -> list[PretextOutput]:
    """Every task's output on ``batch`` from one model forward: what the tasks need, with the mask one of them draws."""
    if not tasks:
        return []
    drawn = [(task.kind, task.draw_mask(batch, model.mask_granularity)) for task in tasks]
    masks = [(kind, mask) for kind, mask in drawn if mask is not None]
    if len(masks) > 1:
        raise ValueError(f"pretext tasks {[kind for kind, _ in masks]} each mask the image: a stage takes one of them")
    wanted = frozenset().union(*(task.reads for task in tasks))
    outputs = model(batch, masks[0][1] if masks else None, wanted)
    return [task(outputs, batch) for task in tasks]


AdapterBuilder = Callable[[FeatureSpec], Adapter]
FieldBuilder = Callable[[int], DensityField]  # input: the geometric adapter's channels
LiftingBuilder = Callable[[int], Lifting]  # input: the lifted features' channels
HeadBuilder = Callable[[HeadInputs], nn.Module]
