"""The recipe's typed sections, and the recipe model assembled from the registry's plugin configs.

The recipe model is built once per frozen registry (``recipe_model(registry)``): every plugin slot is a
discriminated union on ``kind`` of the configs registered for it, so a third-party kind validates
exactly like a built-in. Every section forbids unknown fields.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)

from letsmap.model_layout import layout_problem
from letsmap.palette import BEV_CLASSES
from letsmap.registry import Registry
from letsmap.slots import SLOTS, Slot


class Strict(BaseModel):
    """Base of every recipe section: unknown fields are errors."""

    model_config = ConfigDict(extra="forbid")


# --- core (non-plugin) sections ---------------------------------------------------------------

_SLUG = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
MAX_NAME_LENGTH = 100  # well within a file name's 255 bytes, with room for what is named after it
MAX_SEED = 2**32 - 1  # NumPy's seed range; seed * 1000 + stage * 10 + rank, the per-stage seed, stays within torch's


def _slug(name: str) -> str:
    """A recipe name names its run folder (``runs/<name>``): one path segment, no ``..``, short enough for a file."""
    if not _SLUG.fullmatch(name) or ".." in name:
        raise ValueError(
            "must be a slug (letters, digits, '.', '_', '-'; starting with a letter or digit; no '/', no '..')"
        )
    if len(name) > MAX_NAME_LENGTH:
        raise ValueError(f"must be at most {MAX_NAME_LENGTH} characters (it names the run folder), got {len(name)}")
    return name


RecipeName = Annotated[str, AfterValidator(_slug)]
Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]


class VoxelGridConfig(Strict):
    """Metric voxel grid in the reference camera frame (x right, y down, z forward), metres."""

    x_range: tuple[float, float] = (-28.56, 28.56)  # lateral
    y_range: tuple[float, float] = (-17.0, 3.23)  # height (y down): 17 m up to ~3 m below the camera
    z_range: tuple[float, float] = (0.0, 52.36)  # forward
    voxel_size: float = Field(0.595, gt=0)


class ModelRecipeBase(Strict):
    """Cross-field rules of the ``model`` section (its slot fields are added in ``recipe_model``).

    ``lifting`` and ``voxel_grid`` are optional: a geometry-only model (``geometric``, no
    ``semantic``, no heads) renders depth without them. With a lifting, ``voxel_grid`` defaults
    to ``VoxelGridConfig()``; heads and the semantic pathway read lifted voxels, so they need one.
    """

    pretrain_lifting_gradient: Literal["semantic_only", "both_pathways"] = Field(
        "semantic_only",
        description="in pretraining, what the lifting's loss (T-MAE) trains: the semantic pathway only, sigma "
        "used as a constant weight (the paper's disjoint pathways), or the geometric pathway too",
    )
    pretrain_encoder_gradient: Literal["both_pathways", "geometric_only"] = Field(
        "both_pathways",
        description="in pretraining, which pathways' losses train a trainable backbone encoder: both, or the "
        "geometric pathway only (the semantic pathway's masked pass builds no graph through it), which keeps "
        "T-MAE from reshaping the features the geometry reads, as the paper's frozen DINOv2 does; a frozen "
        "encoder learns from neither",
    )
    bev_head: str = Field(
        "bev",
        description="the head (a name in model.heads) whose BEV maps predict_bev, eval, infer and export read",
    )
    finetune_heads: tuple[str, ...] = Field(
        ("bev",),
        description="the heads (names in model.heads) that train in finetuning stages unless a stage's trainable "
        "says otherwise; every other head trains in pretraining",
    )
    pathway_necks: Literal["per_pathway", "shared"] = Field(
        "per_pathway",
        description="the backbone's trainable neck (e.g. DINOv2's reassembly): one copy per pathway on the shared "
        "encoder (the paper's disjoint pathways), or one neck both pathways train; CNN backbones have none",
    )
    pathway_encoders: Literal["shared", "per_pathway"] = Field(
        "shared",
        description="the backbone: one encoder both pathways read (the paper's frozen DINOv2), or, for a trainable "
        "backbone (frozen = false), a copy of it that the semantic pathway owns, so that T-MAE and the BEV labels "
        "train the copy and the geometric encoder need not serve semantics (a finetuning stage may then freeze it "
        "with its depth); pretrain_encoder_gradient has no effect then: no semantic pass reads the geometric "
        "encoder, though with pretrain_lifting_gradient = both_pathways T-MAE reaches it through the density",
    )

    @model_validator(mode="after")
    def _parts_fit_together(self) -> ModelRecipeBase:
        """A lifting without a voxel grid gets the default grid; then ``model_layout.layout_problem``."""
        lifting = getattr(self, "lifting", None)
        if lifting is not None and getattr(self, "voxel_grid", None) is None:
            self.voxel_grid = VoxelGridConfig()
        problem = layout_problem(
            geometric=getattr(self, "geometric", None) is not None,
            semantic=getattr(self, "semantic", None) is not None,
            lifting=lifting is not None,
            grid=getattr(self, "voxel_grid", None) is not None,
            heads=getattr(self, "heads", {}),
        )
        if problem is not None:
            raise ValueError(problem)
        return self

    @model_validator(mode="after")
    def _own_encoder_has_a_trainable_backbone(self) -> ModelRecipeBase:
        """``pathway_encoders = "per_pathway"`` copies a trainable encoder for the semantic pathway: a frozen one's
        copy would learn nothing, and without both pathways there is nothing to keep apart."""
        if self.pathway_encoders != "per_pathway":
            return self
        if getattr(self, "geometric", None) is None or getattr(self, "semantic", None) is None:
            raise ValueError("model.pathway_encoders = 'per_pathway' needs both model.geometric and model.semantic")
        if getattr(getattr(self, "backbone", None), "frozen", False):
            raise ValueError(
                "model.pathway_encoders = 'per_pathway' needs a trainable backbone (model.backbone.frozen = false): "
                "a frozen encoder's copy would learn nothing"
            )
        return self

    @model_validator(mode="after")
    def _named_heads_are_heads(self) -> ModelRecipeBase:
        """``bev_head`` and ``finetune_heads`` name heads of ``model.heads`` (their defaults name a head that only
        some recipes have, so only values a recipe sets are checked)."""
        heads = getattr(self, "heads", {})
        named = {"bev_head": (self.bev_head,), "finetune_heads": self.finetune_heads}
        for field, names in named.items():
            unknown = [name for name in names if name not in heads]
            if field in self.model_fields_set and unknown:
                raise ValueError(
                    f"model.{field}: unknown head {unknown[0]!r}; valid head names (model.heads): "
                    f"{', '.join(heads) or 'none'}"
                )
        return self


class LabelsConfig(Strict):
    """Which labelled frames a stage trains on (see letsmap.data.splits)."""

    mode: Literal["all", "fraction", "per_group", "fixed", "file"] = "all"
    fraction: float = Field(1.0, gt=0, le=1)  # for mode 'fraction' (0.01 = 1 %)
    set_index: int = Field(0, ge=0)  # which random set of that fraction (the paper uses 3)
    seed: int = 0
    fixed_name: str | None = None  # for mode 'fixed', e.g. SkyEye's "train_1"
    path: Path | None = Field(
        None,
        description="for mode 'file': a label split written by 'letsmap labels select' (the format of a run's "
        "labels/*.json); a relative path is relative to the working directory, as init_from and data.cache are",
    )
    pool: Literal["windows", "frames"] = Field(
        "windows",
        description="what finetuning draws its labels and validation frames from: 'windows', the labelled frames "
        "that start a complete window of the data section (the set then depends on the window and cameras); "
        "'frames', every labelled frame of the split, read as camera 0 at t0 only, so every arm with the same "
        "seed trains and validates on the same frames",
    )

    @model_validator(mode="after")
    def _mode_names_its_split(self) -> LabelsConfig:
        if self.mode == "fixed" and self.fixed_name is None:
            raise ValueError("mode 'fixed' needs fixed_name, the label release's split (e.g. 'train_1')")
        if self.mode == "file" and self.path is None:
            raise ValueError("mode 'file' needs path, a split written by 'letsmap labels select' (e.g. 'split.json')")
        return self


MAX_LR = 1000.0  # far above any learning rate that trains; beyond it the first update overflows the weights


class OptimizerConfig(Strict):
    name: Literal["sgd", "adamw"] = "sgd"
    lr: float = Field(0.005, gt=0, le=MAX_LR)
    momentum: float = 0.9
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)


class ScheduleConfig(Strict):
    name: Literal["constant", "multistep", "cosine"] = "multistep"
    milestones: list[float] = Field(default_factory=list)  # in epochs (fractions allowed)
    factors: list[float] = Field(default_factory=list)  # one per milestone, applied as ``factor_mode`` says
    factor_mode: Literal["of_base", "compound"] = Field(
        "of_base",
        description="multistep: from milestone i the LR is base x factors[i] ('of_base', SkyEye's "
        "multistep_multigamma) or base x factors[0] x ... x factors[i] ('compound', torch's MultiStepLR)",
    )
    warmup_steps: int = Field(0, ge=0)
    min_lr_ratio: float = 0.0  # cosine floor

    @model_validator(mode="after")
    def _milestones_match_factors(self) -> ScheduleConfig:
        if len(self.milestones) != len(self.factors):
            raise ValueError(f"{len(self.milestones)} milestones but {len(self.factors)} factors: give one factor each")
        if any(b <= a for a, b in itertools.pairwise(self.milestones)):
            raise ValueError(f"milestones must increase, got {self.milestones}")
        return self


# What may pick a stage's best.safetensors, per stage mode (the first is the default); all higher is
# better except the losses.
BEST_METRICS: dict[str, tuple[str, ...]] = {
    "finetune": ("miou", *(f"iou/{name}" for name in BEV_CLASSES)),
    "pretrain": ("val/pretext_loss",),
}
LOWER_IS_BETTER = frozenset({"val/pretext_loss"})


class StageRecipe(Strict):
    """One training stage: its losses, data, length, optimiser and what trains."""

    name: str
    mode: Literal["pretrain", "finetune"]
    pretext: list[Any] = Field(min_length=1)  # replaced by the pretext union in recipe_model()
    loss_weights: dict[str, float] = Field(default_factory=dict)  # pretext kind -> weight (default 1)
    labels: LabelsConfig = Field(default_factory=LabelsConfig)
    train_split: str = "train"
    val_split: str | None = "val"
    epochs: float | None = Field(None, gt=0)
    steps: int | None = Field(None, gt=0)  # overrides epochs when set
    batch_size: int = Field(12, ge=1, description="windows of one forward pass, over all processes together")
    accumulate: int = Field(
        1,
        ge=1,
        description="micro-batches of batch_size whose gradients add up to one optimiser step (effective batch "
        "batch_size x accumulate); steps, epochs, eval_every and checkpoint_every count optimiser steps",
    )
    num_workers: int = Field(0, ge=0)
    optimizer: OptimizerConfig = Field(default_factory=OptimizerConfig)
    schedule: ScheduleConfig = Field(default_factory=ScheduleConfig)
    clip_grad_norm: float | None = Field(None, gt=0)
    init_from: str | None = None  # an earlier stage's name or a checkpoint path
    init_keys: list[str] = Field(default_factory=list)  # key prefixes to take from init_from (all if empty)
    trainable: list[str] | None = None  # module prefixes that train (None: the model's default)
    eval_every: int | None = Field(None, ge=1)  # steps; None: at the end of the stage
    best_metric: str | None = Field(
        None,
        validate_default=True,
        description="the evaluation metric that picks best.safetensors: in finetuning 'miou' (default) or "
        "'iou/<class>', in pretraining 'val/pretext_loss' (default, lower is better)",
    )
    log_every: int = Field(10, ge=1)
    checkpoint_every: int | None = Field(None, ge=1)
    feature_cache: bool = Field(
        False,
        description="keep the frozen encoder's maps of unmasked images on disk (<run>/feature_cache), so each image "
        "is encoded once, not once per epoch; off in the paper; refused when the encoder trains or data.augment "
        "changes pixels",
    )

    @field_validator("best_metric")
    @classmethod
    def _known_metric(cls, metric: str | None, info: ValidationInfo) -> str | None:
        mode = info.data.get("mode")
        if mode not in BEST_METRICS:  # the mode itself is the error
            return metric
        valid = BEST_METRICS[mode]
        if metric is None:
            return valid[0]
        if metric not in valid:
            raise ValueError(f"{metric!r} is no {mode} metric; valid: {', '.join(valid)}")
        return metric


class RuntimeConfig(Strict):
    """Where and how a run computes; ``loggers`` (added in ``recipe_model``) are where its records go."""

    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"
    keep_last: int = Field(2, ge=1)
    deterministic: bool = False
    sync_batchnorm: bool = Field(
        True,
        description="with more than one process, BatchNorm layers take their statistics over the global batch "
        "(letsmap.engine.sync_batchnorm); false keeps each process's own; no effect in one process",
    )
    voxel_memory_gib: float = Field(
        8.0, gt=0, description="the most one batch's voxel features may take (refused before the run otherwise)"
    )
    host_allocator: Literal["keep_freed", "system"] = Field(
        "keep_freed",
        description="keep_freed: glibc malloc keeps freed CPU memory for the next step (letsmap.engine.host_memory)",
    )


# --- assembling the plugin unions ---------------------------------------------------------------


def slot_union(registry: Registry, slot: Slot) -> Any:
    """A discriminated union on ``kind`` over every config model registered in ``slot``."""
    configs = [registry.spec(slot, kind).config for kind in registry.kinds(slot)]
    if not configs:
        return Annotated[Any, Field(json_schema_extra={"description": f"no {slot} plugin is installed"})]
    if len(configs) == 1:
        return configs[0]
    return Annotated[Union[tuple(configs)], Field(discriminator="kind")]  # noqa: UP007


def kind_shorthand(value: Any) -> Any:
    """A bare kind name stands for the table ``{ kind = name }`` (``runtime.loggers = ["jsonl"]``)."""
    return {"kind": value} if isinstance(value, str) else value


PATHWAY_STRIDES = (
    "the strides of the backbone maps this pathway's adapter reads (e.g. [2, 4, 8, 16, 32] for a semantic "
    "pathway at stride 2 beside a geometric one at [4, 8, 16, 32]); every map if unset"
)


def recipe_model(registry: Registry) -> type[BaseModel]:
    """The Recipe model for this registry (memoised per registry object)."""
    cached = _RECIPE_MODELS.get(id(registry))
    if cached is not None and cached[0] is registry:
        return cached[1]
    strict = ConfigDict(extra="forbid")
    u = {slot: slot_union(registry, slot) for slot in SLOTS}
    head_union, pretext_union = u["head"], u["pretext"]
    levels = (list[int] | None, Field(None, description=PATHWAY_STRIDES))
    geometric = create_model(
        "GeometricPathway", __config__=strict, adapter=(u["adapter"], ...), field=(u["field"], ...), strides=levels
    )
    semantic = create_model("SemanticPathway", __config__=strict, adapter=(u["adapter"], ...), strides=levels)
    model = create_model(
        "ModelRecipe",
        __base__=ModelRecipeBase,
        backbone=(u["backbone"], ...),
        geometric=(geometric | None, None),
        semantic=(semantic | None, None),
        lifting=(u["lifting"] | None, None),
        voxel_grid=(VoxelGridConfig | None, None),
        heads=(dict[str, head_union], {}),
    )
    stage = create_model("Stage", __base__=StageRecipe, pretext=(list[pretext_union], Field(min_length=1)))
    logger = Annotated[u["logger"], BeforeValidator(kind_shorthand)]
    runtime = create_model(
        "Runtime",
        __base__=RuntimeConfig,
        loggers=(list[logger], Field(default_factory=lambda: ["jsonl"], validate_default=True)),
    )
    recipe = create_model(
        "Recipe",
        __config__=strict,
        name=(RecipeName, ...),
        description=(str, ""),
        seed=(Seed, 0),
        data=(u["dataset"], ...),
        model=(model, ...),
        stages=(list[stage], Field(min_length=1)),
        runtime=(runtime, Field(default_factory=dict, validate_default=True)),
    )
    _RECIPE_MODELS[id(registry)] = (registry, recipe)
    return recipe


_RECIPE_MODELS: dict[int, tuple[Registry, type[BaseModel]]] = {}


def recipe_schema(registry: Registry) -> dict[str, Any]:
    """JSON Schema of recipes for editors (JSON files validate against it as they are)."""
    schema = recipe_model(registry).model_json_schema()
    schema["properties"]["extends"] = {"type": "string", "description": "path of one base recipe"}
    schema["properties"]["unset"] = {
        "type": "array",
        "items": {"type": "string"},
        "description": "dotted key paths removed from the extended recipe before merging (a stage by its name)",
    }
    return schema
