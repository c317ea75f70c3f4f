"""The LetsMap model: a backbone, a geometric and a semantic pathway, a lifting and heads, from slots.

Assembly only; every layer comes from a plugin built with ``registry.build(slot, config)``.
Data flow (paper Sec. 3), for camera 0 at t0 of each window:

- geometric pathway: backbone(I_0) -> adapter -> density field sigma(x), rendered along rays for
  depth and evaluated at voxel centres for the lifting;
- semantic pathway: backbone(I_0 masked, in pretraining) -> adapter; with ``pathway_necks =
  "per_pathway"`` (default) it reads the frozen encoder through its own copy of the backbone's
  trainable neck (e.g. DINOv2's reassembly), so no trained layer serves both pathways; with
  ``pathway_encoders = "per_pathway"`` a trainable backbone (no pretrained DINOv2) is copied whole for it
  (``semantic.backbone``), so each pathway's losses train an encoder of its own; without a semantic pathway
  (the paper's geometric-only ablation) the lifting takes the geometric adapter's features;
- lifting (optional: a geometry-only model has none, nor a grid, heads or BEV):
  2D features (x sigma) -> voxel features V_0 in the grid of camera 0 at t0. With an
  image mask, voxels whose projection is masked are filled with the semantic adapter's common
  mask token [M] (no density: sigma comes from the unmasked image and would leak it). In
  pretraining sigma is a constant weight of the lifting by default (``pretrain_lifting_gradient =
  "semantic_only"``, the paper's disjoint pathways): T-MAE's loss, orders of magnitude larger than
  the photometric one, would otherwise reshape the density field (docs/results/depth_study.md);
  likewise a trainable encoder (no pretrained DINOv2) can learn from the geometric pathway only
  (``pretrain_encoder_gradient = "geometric_only"``), as the paper's frozen one learns from neither;
- heads: ``heads.<name>`` modules; the pretext tasks and ``predict_bev`` call them by name.

``forward(batch, mask, wanted)`` is the one training forward: it computes the named outputs the
step's pretext tasks declare (``letsmap.parts.ModelOutputs``: geometric features with the field
bound to them as a ray renderer, voxels), each once, and the tasks consume them
(``letsmap.parts.run_pretexts``). A pretraining step runs the backbone twice (unmasked for the
geometric pathway, masked for the semantic one) and each adapter once; an unmasked forward runs
the encoder once for both necks (with an encoder of the semantic pathway's own, each encoder once).

``mode`` ("pretrain" or "finetune", ``set_mode``) selects what trains by default
(``default_trainable``) and whether masking is allowed: T-MAE draws a mask in pretraining; in
finetuning masking is off (the paper) and a mask is an error. ``predict_bev`` never masks.
"""

from __future__ import annotations

import copy
from collections.abc import Collection, Iterable
from contextlib import nullcontext
from dataclasses import replace
from typing import Any, Literal

import torch
from pydantic import BaseModel
from torch import Tensor, nn

from letsmap.backbone import Backbone
from letsmap.data.batch import Batch
from letsmap.geometry.camera import pixel_grid
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.model_layout import layout_problem
from letsmap.parts import (
    MODEL_OUTPUTS,
    Adapter,
    BevPrediction,
    DensityField,
    FeatureMap,
    FeatureSpec,
    HeadInputs,
    Lifting,
    ModelOutput,
    ModelOutputs,
    PretextTask,
    RayRenderer,
    VoxelFeatures,
    named_head,
)
from letsmap.registry import Registry

Mode = Literal["pretrain", "finetune"]
LiftingGradient = Literal["semantic_only", "both_pathways"]
EncoderGradient = Literal["both_pathways", "geometric_only"]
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


class Pathway(nn.Module):
    """A pathway's adapter reads the backbone maps at ``levels`` (indices, None: every map)."""

    def __init__(self, adapter: Adapter, levels: tuple[int, ...] | None = None) -> None:
        super().__init__()
        self.adapter, self.levels = adapter, levels

    def read(self, maps: list[Tensor]) -> list[Tensor]:
        """The backbone maps this pathway's adapter reads, finest first as the backbone gives them."""
        return maps if self.levels is None else [maps[i] for i in self.levels]


class GeometricPathway(Pathway):
    """Adapter + density field: ``geometric.adapter``, ``geometric.field``."""

    def __init__(self, adapter: Adapter, field: DensityField, levels: tuple[int, ...] | None = None) -> None:
        super().__init__(adapter, levels)
        self.field = field


OWN_ENCODER = "semantic.backbone."  # the state-dict prefix of the semantic pathway's own backbone (per_pathway)


def holds_own_encoder(keys: Iterable[str]) -> bool:
    """Whether state-dict ``keys`` include the semantic pathway's own backbone (``OWN_ENCODER``)."""
    return any(key.startswith(OWN_ENCODER) for key in keys)


class SemanticPathway(Pathway):
    """The masked adapter ``semantic.adapter`` and, optionally, its own backbone neck ``semantic.neck`` or its
    own whole backbone ``semantic.backbone`` (a trainable encoder of its own, ``model.pathway_encoders``)."""

    def __init__(
        self,
        adapter: Adapter,
        neck: nn.Module | None = None,
        levels: tuple[int, ...] | None = None,
        backbone: Backbone | None = None,
    ) -> None:
        super().__init__(adapter, levels)
        self.neck, self.backbone = neck, backbone


def pathway_inputs(
    backbone: Backbone, strides: list[int] | None, where: str
) -> tuple[FeatureSpec, tuple[int, ...] | None]:
    """The adapter inputs of a pathway that reads the backbone maps at ``strides`` (None: all of them)."""
    every = FeatureSpec(strides=tuple(backbone.strides), channels=tuple(backbone.channels))
    if strides is None:
        return every, None
    missing = sorted(set(strides) - set(every.strides))
    if missing or not strides:
        raise ValueError(f"{where}: the backbone gives maps at strides {list(every.strides)}, not {missing or strides}")
    levels = tuple(i for i, stride in enumerate(every.strides) if stride in strides)
    return FeatureSpec(strides=tuple(every.strides[i] for i in levels),
                       channels=tuple(every.channels[i] for i in levels)), levels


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
        pretrain_encoder_gradient: EncoderGradient = "both_pathways",
        bev_head: str = "bev",
    ) -> None:
        super().__init__()
        problem = layout_problem(
            geometric=geometric is not None,
            semantic=semantic is not None,
            lifting=lifting is not None,
            grid=grid is not None,
            heads=heads,
        )
        if problem is not None:
            raise ValueError(problem)
        self.backbone, self.geometric, self.semantic, self.lifting = backbone, geometric, semantic, lifting
        self.heads = nn.ModuleDict(heads)
        self.grid = grid
        self.ray_chunk = ray_chunk
        self.pretrain_lifting_gradient = pretrain_lifting_gradient
        self.pretrain_encoder_gradient = pretrain_encoder_gradient
        self.finetune_heads = finetune_heads  # heads that train in finetuning; every other head trains in pretraining
        self.bev_head = bev_head  # the head predict_bev reads (recipe model.bev_head)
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

    def train(self, mode: bool = True) -> LetsMapModel:
        """Train mode, except for BatchNorm layers whose parameters are all frozen: a stage that freezes a
        module (its ``trainable`` leaves it out) keeps that module's statistics too, so a frozen geometric
        pathway renders the same depth after finetuning."""
        super().train(mode)
        if mode:
            for module in self.modules():
                params = list(module.parameters(recurse=False))
                if isinstance(module, nn.modules.batchnorm._BatchNorm) and params and not any(
                    p.requires_grad for p in params
                ):
                    module.eval()
        return self

    # --- the forward ------------------------------------------------------------------------------

    @property
    def mask_granularity(self) -> int:
        """Image masks are ``[B, H/g, W/g]`` cells of the backbone's granularity g."""
        return self.backbone.mask_granularity

    def forward(
        self, batch: Batch, mask: Tensor | None = None, wanted: Collection[ModelOutput] = MODEL_OUTPUTS
    ) -> ModelOutputs:
        """The ``wanted`` outputs for camera 0 at t0 of ``batch``; ``mask`` hides patches of the semantic input."""
        return self.forward_reference(batch.images[:, 0, 0], batch.intrinsics[:, 0], mask, wanted)

    def forward_reference(
        self,
        images: Tensor,
        intrinsics: Tensor,
        mask: Tensor | None = None,
        wanted: Collection[ModelOutput] = MODEL_OUTPUTS,
    ) -> ModelOutputs:
        """``forward`` on reference images ``[B, 3, H, W]`` with intrinsics ``[B, 3, 3]``.

        The backbone runs at most twice (unmasked for the geometric pathway, masked for the semantic
        one; once for both necks without a mask) and every adapter at most once.
        """
        if mask is not None and self.mode == "finetune":
            raise ValueError("model: masking is off in finetuning (set_mode('pretrain') for T-MAE)")
        lift = "voxels" in wanted
        if lift:
            self._grid()
        if "geometry" in wanted:
            self._geometric()
        geometric = self.geometric if lift or "geometry" in wanted else None
        semantic = self.semantic if lift else None
        if semantic is None and lift and mask is not None:
            raise ValueError("model: a mask needs the semantic pathway (the recipe has semantic = None)")
        # a trainable encoder learns from the geometric pathway only: the semantic pass builds no graph through it
        hold = geometric is not None and self.mode == "pretrain" and self.pretrain_encoder_gradient == "geometric_only"
        features = semantic_maps = None  # backbone maps of the geometric and of the semantic pathway
        if semantic is not None and semantic.backbone is not None:  # each pathway's own encoder
            features = self.backbone(images) if geometric is not None else None
            semantic_maps = semantic.backbone(images, mask)
        elif geometric is not None and semantic is not None and mask is None and not hold:  # one encoder pass
            necks = (None,) if semantic.neck is None else (None, semantic.neck)
            maps = self.backbone.forward_necks(images, necks)
            features, semantic_maps = maps[0], maps[-1]
        else:
            if geometric is not None:
                features = self.backbone(images)
            if semantic is not None:
                with self.backbone.held_encoder() if hold else nullcontext():
                    semantic_maps = self.backbone(images, mask, semantic.neck)
        image_size = (images.shape[-2], images.shape[-1])
        outputs = ModelOutputs(mask=mask, grid=self.grid, heads=self.heads)
        if geometric is not None:
            outputs.geometry = geometric.adapter(geometric.read(features))
            outputs.rays = RayRenderer(
                geometric.field, outputs.geometry, intrinsics, image_size, self.training, chunk=self.ray_chunk
            )
        if lift:
            semantics = (
                semantic.adapter(semantic.read(semantic_maps), mask) if semantic is not None else outputs.geometry
            )
            outputs.voxels = self._lift(semantics, outputs.geometry, intrinsics, image_size, mask)
        return outputs

    def _lift(
        self,
        semantics: FeatureMap,
        geometry: FeatureMap | None,
        intrinsics: Tensor,
        image_size: tuple[int, int],
        mask: Tensor | None,
    ) -> VoxelFeatures:
        """V_0 from the lifted features times the geometric pathway's density at the voxel centres."""
        density = None
        if geometry is not None:
            density = self._voxel_density(geometry, intrinsics, image_size)
            if self.mode == "pretrain" and self.pretrain_lifting_gradient == "semantic_only":
                density = density.detach()  # disjoint pathways: only the photometric loss shapes geometry
        voxels = self.lifting(semantics, intrinsics, image_size, self.grid, density)
        return voxels if mask is None else self._fill_masked(voxels)

    def _voxel_density(self, geometry: FeatureMap, intrinsics: Tensor, image_size: tuple[int, int]) -> Tensor:
        """The field at every voxel centre of the grid: sigma ``[B, 1, Y, Z, X]``."""
        grid = self._grid()
        batch = intrinsics.shape[0]
        centres = grid.centres(device=intrinsics.device).reshape(1, -1, 3).expand(batch, -1, -1)
        sigma = self._geometric().field(geometry, centres, intrinsics, image_size)  # [B, N]
        return sigma.reshape(batch, 1, *grid.shape)

    def _fill_masked(self, voxels: VoxelFeatures) -> VoxelFeatures:
        """Masked voxels (inside the view) take the mask token [M]: V = v * V + (1 - v) * [M]."""
        token = getattr(self.semantic.adapter, "mask_token", None)  # [1, F, 1, 1]
        if token is None or voxels.visible is None:
            raise ValueError(
                "model: masking needs a semantic adapter with a mask token and a lifting that "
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

    @property
    def lifted_stride(self) -> int | None:
        """The stride of the feature map the lifting reads (the semantic adapter's, else the geometric one's)."""
        if self.lifting is None:
            return None
        lifted = self.semantic.adapter if self.semantic is not None else self._geometric().adapter
        return int(lifted.out_stride)

    def head(self, name: str) -> nn.Module:
        """``heads.<name>``, or an error listing the heads the recipe defines."""
        return named_head(self.heads, name)

    # --- inference -----------------------------------------------------------------------------------

    @torch.no_grad()
    def pathway_features(self, images: Tensor) -> dict[str, Tensor]:
        """Each pathway's adapter features ``[B, C, h, w]`` of unmasked images ``[B, 3, H, W]`` (what a probe
        reads), from the encoder passes the unmasked forward takes (one, or one per pathway's own encoder)."""
        necks: list[nn.Module | None] = [None] if self.geometric is not None else []  # the geometric maps first
        own_encoder = self.semantic is not None and self.semantic.backbone is not None
        if self.semantic is not None and not own_encoder and (self.semantic.neck is not None or not necks):
            necks.append(self.semantic.neck)  # the semantic maps last (the same ones without a neck of its own)
        maps = self.backbone.forward_necks(images, necks) if necks else []
        if own_encoder:
            maps.append(self.semantic.backbone(images))
        out = {}
        if self.geometric is not None:
            out["geometric"] = self.geometric.adapter(self.geometric.read(maps[0])).features
        if self.semantic is not None:
            out["semantic"] = self.semantic.adapter(self.semantic.read(maps[-1]), None).features
        return out

    def predict_bev(self, batch: Batch) -> BevPrediction:
        """Semantic BEV logits of camera 0 at t0, no masking."""
        return self.predict_bev_of(batch.images[:, 0, 0], batch.intrinsics[:, 0])

    def predict_bev_of(self, images: Tensor, intrinsics: Tensor) -> BevPrediction:
        """BEV logits of reference images ``[B, 3, H, W]`` with intrinsics ``[B, 3, 3]`` (what ONNX exports)."""
        voxels = self.forward_reference(images, intrinsics, wanted={"voxels"}).voxels
        return self.head(self.bev_head)(voxels)

    def predict_depth(self, batch: Batch) -> Tensor:
        """Rendered depth ``[B, H, W]`` of camera 0 at t0 (bin centres, deterministic; no autograd graph)."""
        return self.predict_depth_of(batch.images[:, 0, 0], batch.intrinsics[:, 0])

    def predict_bev_and_depth(self, batch: Batch) -> tuple[BevPrediction, Tensor]:
        """``predict_bev`` and ``predict_depth`` of camera 0 at t0 from one pass of the encoder and adapters."""
        return self.predict_bev_and_depth_of(batch.images[:, 0, 0], batch.intrinsics[:, 0])

    @torch.no_grad()
    def predict_depth_of(self, images: Tensor, intrinsics: Tensor) -> Tensor:
        """Rendered depth ``[B, H, W]`` of reference images ``[B, 3, H, W]`` with intrinsics ``[B, 3, 3]``."""
        return self._render_depth(self.forward_reference(images, intrinsics, wanted={"geometry"}).rays, images.shape)

    @torch.no_grad()
    def predict_bev_and_depth_of(self, images: Tensor, intrinsics: Tensor) -> tuple[BevPrediction, Tensor]:
        """``predict_bev_of`` and ``predict_depth_of`` of the same images from one pass of the encoder and
        the adapters (the lifting needs the geometric pathway's features anyway)."""
        outputs = self.forward_reference(images, intrinsics, wanted={"voxels", "geometry"})
        return self.head(self.bev_head)(outputs.voxels), self._render_depth(outputs.rays, images.shape)

    @staticmethod
    def _render_depth(rays: RayRenderer, image_shape: torch.Size) -> Tensor:
        """Depth ``[B, H, W]`` at every pixel of images ``image_shape [B, 3, H, W]``, at the bin centres."""
        batch_size, _, height, width = image_shape
        uv = pixel_grid(height, width, device=rays.intrinsics.device).reshape(1, -1, 2).expand(batch_size, -1, -1)
        return replace(rays, stratified=False).render(uv).depth.reshape(batch_size, height, width)


def build_model(cfg: BaseModel, registry: Registry) -> LetsMapModel:
    """Assemble a model from the ``model`` section of a validated recipe."""
    backbone = registry.build("backbone", cfg.backbone)
    geometric = semantic = None
    if cfg.geometric is not None:
        inputs, levels = pathway_inputs(backbone, cfg.geometric.strides, "model.geometric.strides")
        adapter = registry.build("adapter", cfg.geometric.adapter)(inputs)
        field = registry.build("field", cfg.geometric.field)(adapter.out_channels)
        geometric = GeometricPathway(adapter, field, levels)
    if cfg.semantic is not None:
        # the recipe has checked that a copy is trainable and that a geometric pathway reads the original
        own_backbone = copy.deepcopy(backbone) if cfg.pathway_encoders == "per_pathway" else None
        shared_neck = backbone.trainable_neck()
        own_neck = cfg.pathway_necks == "per_pathway" and geometric is not None and own_backbone is None
        neck = copy.deepcopy(shared_neck) if own_neck and shared_neck is not None else None  # a copy brings its own
        inputs, levels = pathway_inputs(backbone, cfg.semantic.strides, "model.semantic.strides")
        adapter = registry.build("adapter", cfg.semantic.adapter)(inputs)
        semantic = SemanticPathway(adapter, neck, levels, own_backbone)
    if cfg.lifting is None:  # geometry only: the recipe model has checked there is nothing to lift for
        return LetsMapModel(backbone, geometric, semantic, None, {}, None)
    lifted = semantic.adapter if semantic is not None else geometric.adapter
    lifting = registry.build("lifting", cfg.lifting)(lifted.out_channels)
    grid = grid_spec(cfg.voxel_grid)
    head_inputs = HeadInputs(channels=lifting.out_channels, stride=lifted.out_stride, grid=grid,
                             density=geometric is not None)
    heads = {name: registry.build("head", head_cfg)(head_inputs) for name, head_cfg in cfg.heads.items()}
    return LetsMapModel(
        backbone, geometric, semantic, lifting, heads, grid, pretrain_lifting_gradient=cfg.pretrain_lifting_gradient,
        finetune_heads=tuple(cfg.finetune_heads), pretrain_encoder_gradient=cfg.pretrain_encoder_gradient,
        bev_head=cfg.bev_head,
    )


def build_pretexts(cfgs: list[Any], registry: Registry) -> list[PretextTask]:
    """The pretext tasks of a stage, in recipe order."""
    return [registry.build("pretext", cfg) for cfg in cfgs]
