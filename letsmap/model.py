"""The LetsMap model: a backbone, a geometric and a semantic pathway, a lifting and heads, from slots.

Assembly only; every layer comes from a plugin built with ``registry.build(slot, config)``.
Data flow (paper Sec. 3), for camera 0 at t0 of each window:

- geometric pathway: backbone(I_0) -> adapter -> density field sigma(x), rendered along rays for
  depth and evaluated at voxel centres for the lifting;
- semantic pathway: backbone(I_0 masked, in pretraining) -> adapter; with ``pathway_necks =
  "per_pathway"`` (default) it reads the frozen encoder through its own copy of the backbone's
  trainable neck (e.g. DINOv2's reassembly), so no trained layer serves both pathways; without a semantic pathway
  (the paper's geometric-only ablation) the lifting takes the geometric adapter's features;
- lifting (optional: a geometry-only model has none, nor a grid, heads or BEV):
  2D features (x sigma) -> voxel features V_0 in the grid of camera 0 at t0. With an
  image mask, voxels whose projection is masked are filled with the semantic adapter's common
  mask token [M] (no density: sigma comes from the unmasked image and would leak it). In
  pretraining sigma is a constant weight of the lifting by default (``pretrain_lifting_gradient =
  "semantic_only"``, the paper's disjoint pathways): T-MAE's loss, orders of magnitude larger than
  the photometric one, would otherwise reshape the density field (docs/results/depth_study.md);
- heads: ``heads.<name>`` modules; the pretext tasks and ``predict_bev`` call them by name.

``mode`` ("pretrain" or "finetune", ``set_mode``) selects what trains by default
(``default_trainable``) and whether masking is allowed: the T-MAE pretext passes a mask to
``lift`` in pretraining; in finetuning masking is off (the paper) and a mask is an error.
``predict_bev`` never masks.
"""

from __future__ import annotations

import copy
from typing import Any, Literal

import torch
from pydantic import BaseModel
from torch import Tensor, nn

from letsmap.backbone import Backbone
from letsmap.data.batch import Batch
from letsmap.geometry.camera import pixel_grid
from letsmap.geometry.chunking import map_chunks
from letsmap.geometry.rays import distance_to_depth, ray_directions, sample_along_rays
from letsmap.geometry.rendering import expected_depth, opacity, render_weights
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.parts import (
    Adapter,
    BevPrediction,
    DensityField,
    FeatureMap,
    FeatureSpec,
    HeadInputs,
    Lifting,
    PretextTask,
    RayDepth,
    VoxelFeatures,
)
from letsmap.registry import Registry

Mode = Literal["pretrain", "finetune"]
LiftingGradient = Literal["semantic_only", "both_pathways"]
MODES: tuple[Mode, ...] = ("pretrain", "finetune")


def grid_spec(config: Any) -> VoxelGridSpec:
    """The geometry's grid spec from a recipe's ``voxel_grid`` section (ranges must be whole voxels)."""
    size = config.voxel_size
    counts = []
    for axis, (low, high) in (("x", config.x_range), ("y", config.y_range), ("z", config.z_range)):
        cells = (high - low) / size
        if high <= low or abs(cells - round(cells)) > 1e-3 or round(cells) < 1:
            raise ValueError(
                f"voxel_grid.{axis}_range {low, high}: must span a positive whole number of voxels of {size} m "
                f"(got {cells:.4f})"
            )
        counts.append(round(cells))
    nx, ny, nz = counts
    return VoxelGridSpec(
        voxel_size=size, nx=nx, ny=ny, nz=nz, x_min=config.x_range[0], y_min=config.y_range[0], z_min=config.z_range[0]
    )


class GeometricPathway(nn.Module):
    """Adapter + density field: ``geometric.adapter``, ``geometric.field``."""

    def __init__(self, adapter: Adapter, field: DensityField) -> None:
        super().__init__()
        self.adapter, self.field = adapter, field


class SemanticPathway(nn.Module):
    """The masked adapter ``semantic.adapter`` and, optionally, its own backbone neck ``semantic.neck``."""

    def __init__(self, adapter: Adapter, neck: nn.Module | None = None) -> None:
        super().__init__()
        self.adapter, self.neck = adapter, neck


class LetsMapModel(nn.Module):
    """The assembled model; see the module docstring for the data flow and names."""

    def __init__(
        self,
        backbone: Backbone,
        geometric: GeometricPathway | None,
        semantic: SemanticPathway | None,
        lifting: Lifting | None,
        heads: dict[str, nn.Module],
        grid: VoxelGridSpec | None,
        ray_chunk: int = 8192,
        pretrain_lifting_gradient: LiftingGradient = "semantic_only",
        finetune_heads: tuple[str, ...] = (),
    ) -> None:
        super().__init__()
        if geometric is None and semantic is None:
            raise ValueError("model: at least one of the geometric and semantic pathways is needed")
        if lifting is None and (semantic is not None or heads):
            raise ValueError("model: the semantic pathway and heads read lifted voxels: they need model.lifting")
        if (lifting is None) != (grid is None):
            raise ValueError("model: a lifting and a voxel grid come together (model.lifting, model.voxel_grid)")
        self.backbone, self.geometric, self.semantic, self.lifting = backbone, geometric, semantic, lifting
        self.heads = nn.ModuleDict(heads)
        self.grid = grid
        self.ray_chunk = ray_chunk
        self.pretrain_lifting_gradient = pretrain_lifting_gradient
        self.finetune_heads = finetune_heads  # heads that train in finetuning; every other head trains in pretraining
        self.mode: Mode = "pretrain"

    # --- modes and what trains ---------------------------------------------------------------------

    def set_mode(self, mode: Mode) -> None:
        """Select pretraining (masking allowed) or finetuning (masking off)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode = mode

    def default_trainable(self, mode: Mode) -> list[str]:
        """Module prefixes that train by default: never a frozen backbone's encoder.

        Both pathways and the lifting train in both modes; the ``finetune_heads`` (recipe
        ``model.finetune_heads``, default ``bev``) train in finetuning, every other head (e.g. ``rgb``)
        in pretraining. A stage's ``trainable`` overrides this.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if self.backbone.frozen:  # layers added on top of the pretrained encoder (e.g. a ViT's neck) still train
            prefixes = [
                f"backbone.{name}"
                for name, child in self.backbone.named_children()
                if name != "encoder" and any(p.requires_grad for p in child.parameters())
            ]
        else:
            prefixes = ["backbone"]
        prefixes += [name for name in ("geometric", "semantic", "lifting") if getattr(self, name) is not None]
        finetune = mode == "finetune"
        prefixes += [f"heads.{name}" for name in self.heads if (name in self.finetune_heads) == finetune]
        return prefixes

    # --- pathways ----------------------------------------------------------------------------------

    def encode(self, images: Tensor, mask: Tensor | None = None, semantic: bool = False) -> list[Tensor]:
        """Backbone maps of ``images [N, 3, H, W]`` (``mask [N, H/g, W/g]``, True = masked).

        ``semantic``: through the semantic pathway's own neck where it has one (else the shared one).
        """
        neck = self.semantic.neck if semantic and self.semantic is not None else None
        return self.backbone(images, mask, neck)

    def geometric_features(self, features: list[Tensor]) -> FeatureMap:
        """The geometric adapter over unmasked backbone maps."""
        return self._geometric().adapter(features)

    def render_rays(
        self, geometry: FeatureMap, intrinsics: Tensor, uv: Tensor, image_size: tuple[int, int], stratified: bool
    ) -> RayDepth:
        """Volume-render the field along the rays of pixels ``uv [B, R, 2]`` of the reference camera."""
        field = self._geometric().field

        def render(uv_chunk: Tensor) -> tuple[Tensor, Tensor]:
            directions = ray_directions(uv_chunk, intrinsics)  # [B, r, 3]
            distances = sample_along_rays(
                field.near,
                field.far,
                field.samples_per_ray,
                shape=uv_chunk.shape[:2],
                spacing=field.spacing,
                stratified=stratified,
                device=uv_chunk.device,
            )  # [B, r, S]
            sigma = field.along_rays(geometry, directions, distances, intrinsics, image_size)  # [B, r, S]
            weights = render_weights(sigma, distances)  # [B, r, S]
            return distance_to_depth(expected_depth(weights, distances), directions), opacity(weights)

        depth, alpha = map_chunks(render, uv, chunk_size=self.ray_chunk, dim=1)
        return RayDepth(uv=uv, depth=depth, opacity=alpha)

    def voxel_density(self, geometry: FeatureMap, intrinsics: Tensor, image_size: tuple[int, int]) -> Tensor:
        """The field at every voxel centre of the grid: sigma ``[B, 1, Y, Z, X]``."""
        grid = self._grid()
        batch = intrinsics.shape[0]
        centres = grid.centres(device=intrinsics.device).reshape(1, -1, 3).expand(batch, -1, -1)
        sigma = self._geometric().field(geometry, centres, intrinsics, image_size)  # [B, N]
        return sigma.reshape(batch, 1, *grid.shape)

    def lift(self, images: Tensor, intrinsics: Tensor, mask: Tensor | None = None) -> VoxelFeatures:
        """V_0 of reference images ``[B, 3, H, W]`` with intrinsics ``[B, 3, 3]``; ``mask`` hides patches."""
        if mask is not None and self.mode == "finetune":
            raise ValueError("model.lift: masking is off in finetuning (set_mode('pretrain') for T-MAE)")
        grid = self._grid()
        image_size = (images.shape[-2], images.shape[-1])
        own_neck = self.semantic.neck if self.semantic is not None else None
        masked: list[Tensor] | None = None  # the semantic pathway's backbone maps
        if mask is None and own_neck is not None:  # both necks from one encoder pass
            features, masked = self.backbone.forward_necks(images, (None, own_neck))
        else:
            features = self.encode(images)
        density = None
        geometry = None
        if self.geometric is not None:
            geometry = self.geometric_features(features)
            density = self.voxel_density(geometry, intrinsics, image_size)
            if self.mode == "pretrain" and self.pretrain_lifting_gradient == "semantic_only":
                density = density.detach()  # disjoint pathways: only the photometric loss shapes geometry
        if self.semantic is not None:
            if masked is None:
                masked = features if mask is None else self.encode(images, mask, semantic=True)
            semantics = self.semantic.adapter(masked, mask)
        elif mask is not None:
            raise ValueError("model.lift: a mask needs the semantic pathway (the recipe has semantic = None)")
        else:
            semantics = geometry
        voxels = self.lifting(semantics, intrinsics, image_size, grid, density)
        if mask is None:
            return voxels
        return self._fill_masked(voxels)

    def _fill_masked(self, voxels: VoxelFeatures) -> VoxelFeatures:
        """Masked voxels (inside the view) take the mask token [M]: V = v * V + (1 - v) * [M]."""
        token = getattr(self.semantic.adapter, "mask_token", None)  # [1, F, 1, 1]
        if token is None or voxels.visible is None:
            raise ValueError(
                "model.lift: masking needs a semantic adapter with a mask token and a lifting that "
                "reports voxel visibility"
            )
        visible = voxels.visible * voxels.valid
        hidden = (1 - voxels.visible) * voxels.valid
        filled = voxels.features * visible + token[..., None].to(voxels.features.dtype) * hidden
        return VoxelFeatures(features=filled, valid=voxels.valid, density=voxels.density, visible=voxels.visible)

    def _geometric(self) -> GeometricPathway:
        if self.geometric is None:
            raise ValueError("this model has no geometric pathway (recipe: model.geometric is None)")
        return self.geometric

    def _grid(self) -> VoxelGridSpec:
        """The voxel grid; a geometry-only model has none and cannot lift (nor predict BEV)."""
        if self.lifting is None or self.grid is None:
            raise ValueError(
                "this model has no lifting and no voxel grid (recipe: model.lifting is not set), so it cannot lift "
                "images into voxels nor predict BEV: set model.lifting (and model.voxel_grid) in the recipe"
            )
        return self.grid

    def head(self, name: str) -> nn.Module:
        """``heads.<name>``, or an error listing the heads the recipe defines."""
        if name not in self.heads:
            raise KeyError(f"the recipe defines no head '{name}' (model.heads has: {', '.join(self.heads) or 'none'})")
        return self.heads[name]

    # --- inference -----------------------------------------------------------------------------------

    def predict_bev(self, batch: Batch) -> BevPrediction:
        """Semantic BEV logits of camera 0 at t0, no masking."""
        return self.predict_bev_of(batch.images[:, 0, 0], batch.intrinsics[:, 0])

    def predict_bev_of(self, images: Tensor, intrinsics: Tensor) -> BevPrediction:
        """BEV logits of reference images ``[B, 3, H, W]`` with intrinsics ``[B, 3, 3]`` (what ONNX exports)."""
        voxels = self.lift(images, intrinsics)
        return self.head("bev")(voxels)

    def predict_depth(self, batch: Batch) -> Tensor:
        """Rendered depth ``[B, H, W]`` of camera 0 at t0 (bin centres, deterministic; no autograd graph)."""
        return self.predict_depth_of(batch.images[:, 0, 0], batch.intrinsics[:, 0])

    @torch.no_grad()
    def predict_depth_of(self, images: Tensor, intrinsics: Tensor) -> Tensor:
        """Rendered depth ``[B, H, W]`` of reference images ``[B, 3, H, W]`` with intrinsics ``[B, 3, 3]``."""
        batch_size, _, height, width = images.shape
        geometry = self.geometric_features(self.encode(images))
        uv = pixel_grid(height, width, device=images.device).reshape(1, -1, 2).expand(batch_size, -1, -1)
        rays = self.render_rays(geometry, intrinsics, uv, (height, width), stratified=False)
        return rays.depth.reshape(batch_size, height, width)

def build_model(cfg: BaseModel, registry: Registry) -> LetsMapModel:
    """Assemble a model from the ``model`` section of a validated recipe."""
    if cfg.geometric is None and cfg.semantic is None:  # checked first: the lifting's input comes from one of them
        raise ValueError("model: at least one of model.geometric and model.semantic is needed")
    backbone = registry.build("backbone", cfg.backbone)
    inputs = FeatureSpec(strides=tuple(backbone.strides), channels=tuple(backbone.channels))
    geometric = semantic = None
    if cfg.geometric is not None:
        adapter = registry.build("adapter", cfg.geometric.adapter)(inputs)
        geometric = GeometricPathway(adapter, registry.build("field", cfg.geometric.field)(adapter.out_channels))
    if cfg.semantic is not None:
        shared_neck = backbone.trainable_neck()
        own_neck = cfg.pathway_necks == "per_pathway" and geometric is not None and shared_neck is not None
        neck = copy.deepcopy(shared_neck) if own_neck else None
        semantic = SemanticPathway(registry.build("adapter", cfg.semantic.adapter)(inputs), neck)
    if cfg.lifting is None:  # geometry only: the recipe model has checked there is nothing to lift for
        return LetsMapModel(backbone, geometric, semantic, None, {}, None)
    lifted = semantic.adapter if semantic is not None else geometric.adapter
    lifting = registry.build("lifting", cfg.lifting)(lifted.out_channels)
    grid = grid_spec(cfg.voxel_grid)
    head_inputs = HeadInputs(channels=lifting.out_channels, stride=lifted.out_stride, grid=grid)
    heads = {name: registry.build("head", head_cfg)(head_inputs) for name, head_cfg in cfg.heads.items()}
    return LetsMapModel(
        backbone, geometric, semantic, lifting, heads, grid, pretrain_lifting_gradient=cfg.pretrain_lifting_gradient,
        finetune_heads=tuple(cfg.finetune_heads),
    )


def build_pretexts(cfgs: list[Any], registry: Registry) -> list[PretextTask]:
    """The pretext tasks of a stage, in recipe order."""
    return [registry.build("pretext", cfg) for cfg in cfgs]
