"""Typed recipes: pydantic models whose plugin slots are discriminated unions on ``kind``.

The recipe model is built once from the frozen registry (``recipe_model(registry)``), so a
third-party kind validates exactly like a built-in. Files are TOML (comments for the header
command, no implicit type coercions, a parser in the standard library) or JSON, validated strictly
(``"no"`` is not False, ``1`` not True, ``"7"`` not 7; numbers finite). A recipe may
``extends = "base.toml"`` one base recipe (resolved relative to the file): tables merge deeply, except a
table whose ``kind`` changes, which replaces the inherited one; ``stages`` merge by name; other lists
replace; ``unset = ["stages.finetune.init_from"]`` removes inherited keys first. ``--set a.b.c=value``
overrides are applied after merging, values parsed as TOML.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)

from letsmap.errors import LetsMapError
from letsmap.model_layout import layout_problem
from letsmap.palette import BEV_CLASSES
from letsmap.registry import Registry, nearest_kind
from letsmap.slots import SLOTS, Slot

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

RECIPE_SUFFIXES = (".toml", ".json")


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


# --- reading files ------------------------------------------------------------------------------


class RecipeError(LetsMapError):
    """One or more problems with one recipe file, each naming the file and the field path."""

    def __init__(self, path: Path | str, problems: Sequence[str]) -> None:
        self.path, self.problems = Path(path), list(problems)
        super().__init__("\n".join(f"{self.path}: {p}" for p in self.problems))


def read_recipe_file(path: Path) -> dict[str, Any]:
    """Parse one TOML or JSON file into a dict (no ``extends`` resolution)."""
    if not path.is_file():
        raise RecipeError(path, ["file not found"])
    if path.suffix not in RECIPE_SUFFIXES:
        raise RecipeError(path, [f"unsupported recipe format '{path.suffix}': use one of {RECIPE_SUFFIXES}"])
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise RecipeError(path, [f"not UTF-8 text (byte {error.start}): save the recipe as UTF-8"]) from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as error:
        raise RecipeError(path, [f"cannot parse: {error}"]) from error
    except RecursionError:
        raise RecipeError(path, ["nested too deeply to parse: a recipe is a few levels of tables"]) from None
    if not isinstance(data, dict):
        raise RecipeError(path, ["a recipe must be a table/object at the top level"])
    return data


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Tables merge key by key, except one whose ``kind`` changes: it replaces the inherited table, whose
    fields belong to another kind. Anything else (lists included) is replaced by the override."""
    merged = dict(base)
    for key, value in override.items():
        inherited = merged.get(key)
        if isinstance(value, Mapping) and isinstance(inherited, Mapping) and _same_kind(inherited, value):
            merged[key] = deep_merge(inherited, value)
        else:
            merged[key] = value
    return merged


def _same_kind(inherited: Mapping[str, Any], override: Mapping[str, Any]) -> bool:
    return override.get("kind", inherited.get("kind")) == inherited.get("kind")


def _stage_names(stages: Any) -> list[str] | None:
    """The names of a stage list whose every entry is a table with a string name (else None)."""
    named = isinstance(stages, list) and all(isinstance(s, Mapping) and isinstance(s.get("name"), str) for s in stages)
    if not named:
        return None
    return [s["name"] for s in stages]


def merge_stages(inherited: Any, stages: Any, path: Path) -> Any:
    """A child's stages over the inherited ones, by name: a stage of an inherited name merges into it (as tables
    do) and keeps its place; a new stage goes after the inherited stage the child names before it (before the
    first one it names, when it comes first; at the end, when the child names none). Inherited stages the child
    does not name stay (``unset`` removes them). Lists without names replace, as lists do."""
    names, inherited_names = _stage_names(stages), _stage_names(inherited)
    if names is None or inherited_names is None:
        return stages
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise RecipeError(path, [f"stages: the name {repeated[0]!r} is given to more than one stage"])
    merged = list(inherited)
    named = [n for n in names if n in inherited_names]
    position = inherited_names.index(named[0]) if named else len(merged)
    for stage in stages:
        current = [s["name"] for s in merged]
        if stage["name"] in current:
            index = current.index(stage["name"])
            merged[index] = deep_merge(merged[index], stage)
            position = index + 1
        else:
            merged.insert(position, stage)
            position += 1
    return merged


def remove_inherited(data: dict[str, Any], dotted: str, path: Path) -> None:
    """Delete one ``unset`` path (``a.b.c``; a stage by its name or index: ``stages.finetune.init_from``)."""
    parts = dotted.split(".")
    node: Any = data
    for i, part in enumerate(parts):
        where = ".".join(parts[: i + 1])
        if isinstance(node, list):
            index = _list_index(node, part)
            if index is None:
                raise RecipeError(path, [f"unset: {where!r} names no stage or index of what the recipe extends"])
            if i == len(parts) - 1:
                del node[index]
                return
            node = node[index]
        elif isinstance(node, dict) and part in node:
            if i == len(parts) - 1:
                del node[part]
                return
            node = node[part]
        else:
            raise RecipeError(path, [f"unset: {where!r} is not in the recipe it extends: nothing to remove"])


def _list_index(items: list[Any], part: str) -> int | None:
    """``part`` as a position in ``items``: a digit, or the name of a table in it (a stage's name)."""
    if part.isdigit():
        return int(part) if int(part) < len(items) else None
    names = [item.get("name") if isinstance(item, Mapping) else None for item in items]
    return names.index(part) if part in names else None


def load_raw(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The recipe dict with its ``extends`` chain resolved relative to each file: the child's ``unset`` paths
    are removed from the base first, then the child merges over it (``deep_merge``, stages by name)."""
    path = path.resolve()
    if path in _chain:
        raise RecipeError(path, [f"circular extends: {' -> '.join(str(p) for p in (*_chain, path))}"])
    data = read_recipe_file(path)
    base = data.pop("extends", None)
    unset = data.pop("unset", [])
    if base is None:
        if unset:
            raise RecipeError(path, ["unset: removes keys of the recipe it extends, and this one extends none"])
        return data
    if not isinstance(base, str):
        raise RecipeError(path, ["extends: must be one path (a string) to a base recipe"])
    if not isinstance(unset, list) or not all(isinstance(u, str) and u for u in unset):
        raise RecipeError(path, ["unset: must be a list of dotted key paths, e.g. [\"stages.finetune.init_from\"]"])
    base_path = (path.parent / base).resolve()
    if not base_path.is_file():
        raise RecipeError(path, [f"extends: base recipe not found: {base_path}"])
    inherited = load_raw(base_path, (*_chain, path))
    for dotted in unset:
        remove_inherited(inherited, dotted, path)
    stages = data.pop("stages", None)
    merged = deep_merge(inherited, data)
    if stages is not None:
        merged["stages"] = merge_stages(inherited.get("stages"), stages, path)
    return merged


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a", "b", "c"], value); the value is read as TOML, else as a string."""
    if "=" not in text:
        raise ValueError(f"--set '{text}': expected dotted.path=value")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ValueError(f"--set '{text}': empty segment in the dotted path")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``--set`` overrides; integer segments index into lists (``stages.0.epochs=3``), and a stage is also
    found by its name (``stages.finetune.epochs=3``)."""
    for text in overrides:
        parts, value = parse_override(text)
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                index = _list_index(node, part)
                if index is None:
                    raise ValueError(f"--set '{text}': '{part}' is no index or stage name of a list of {len(node)}")
                if last:
                    node[index] = value
                else:
                    node = node[index]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
            else:
                raise ValueError(f"--set '{text}': '{'.'.join(parts[:i])}' is not a table")
    return data


# --- validation with one readable report -------------------------------------------------------


def _field_path(loc: Sequence[Any]) -> str:
    """A pydantic loc as a dotted path (``_without_union_tags`` drops the tags pydantic inserts)."""
    return ".".join(str(p) for p in loc)


def _slot_of(loc: Sequence[Any]) -> Slot | None:
    names = [p for p in loc if isinstance(p, str)]
    if names[:1] == ["data"]:
        return "dataset"
    if names[:2] == ["model", "backbone"]:
        return "backbone"
    if names[:2] == ["model", "lifting"]:
        return "lifting"
    if names[:2] == ["model", "heads"]:
        return "head"
    if names[:1] == ["stages"] and "pretext" in names:
        return "pretext"
    if names[:2] == ["runtime", "loggers"]:
        return "logger"
    if names[:2] in (["model", "geometric"], ["model", "semantic"]) and len(names) > 2:
        return "field" if names[2] == "field" else "adapter"
    return None


def describe_errors(error: ValidationError, registry: Registry, data: Mapping[str, Any]) -> list[str]:
    """Turn pydantic errors into lines naming the field path and, for kinds, the valid kinds."""
    problems = []
    for item in error.errors(include_url=False):
        loc = list(item["loc"])
        kind_error = item["type"] in ("union_tag_invalid", "union_tag_not_found") or (
            loc and loc[-1] == "kind" and item["type"] == "literal_error"
        )
        slot = _slot_of(loc)
        if kind_error and slot is not None:
            if loc[-1] != "kind":
                loc.append("kind")
            valid = registry.kinds(slot)
            given = item.get("input")
            given = given.get("kind") if isinstance(given, Mapping) else given
            conflict = registry.conflict(slot, given) if isinstance(given, str) else None
            if conflict is not None:
                problems.append(f"{_field_path(loc)}: {conflict}")
                continue
            near = nearest_kind(str(given), valid) if given is not None else None
            hint = f"; did you mean '{near}'?" if near else ""
            problems.append(f"{_field_path(loc)}: unknown {slot} kind {given!r}; valid kinds: {', '.join(valid)}{hint}")
            continue
        problems.append(
            f"{_field_path(_without_union_tags(loc, data))}: {item['msg']} (got {_short(item.get('input'))})"
        )
    return problems


def _without_union_tags(loc: Sequence[Any], data: Any) -> list[Any]:
    """pydantic puts the union tag (the kind) after a discriminated field; walk the data to drop it."""
    clean, node = [], data
    for part in loc:
        if isinstance(node, Mapping) and part not in node and node.get("kind") == part:
            continue  # a tag, not a key
        if isinstance(node, str) and node == part:
            continue  # the tag of a kind given by name alone
        clean.append(part)
        if isinstance(node, Mapping):
            node = node.get(part)
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
        else:
            node = None
    return clean


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True)
class LoadedRecipe:
    """A validated recipe and where it came from."""

    path: Path
    recipe: BaseModel
    raw: dict[str, Any]


MAX_NESTING = 32  # a recipe is a few levels of tables; deeper is a damaged or crafted file


def _values(data: Any) -> Iterator[tuple[str, Any, int]]:
    """Every value of a parsed recipe with its dotted path and nesting depth, in file order (no recursion, so a
    crafted depth cannot exhaust the stack)."""
    stack: list[tuple[str, Any, int]] = [("", data, 0)]
    while stack:
        where, value, depth = stack.pop()
        yield where, value, depth
        items = value.items() if isinstance(value, Mapping) else enumerate(value) if isinstance(value, list) else ()
        children = [(f"{where}.{key}".lstrip("."), child, depth + 1) for key, child in items]
        stack.extend(reversed(children))


def recipe_value_problems(data: Any) -> list[str]:
    """A nesting deeper than ``MAX_NESTING``, or the paths of every inf / nan (no setting means anything by them)."""
    problems = []
    for where, value, depth in _values(data):
        if depth > MAX_NESTING:
            section = where.split(".")[0]
            return [f"{section}: nested more than {MAX_NESTING} levels deep; a recipe is a few levels of tables"]
        if isinstance(value, float) and not math.isfinite(value):
            problems.append(f"{where or '<recipe>'}: {value} is not a finite number")
    return problems


def validate_recipe(data: dict[str, Any], registry: Registry, path: Path | str = "<recipe>") -> BaseModel:
    """Validate a recipe dict strictly (as JSON: lists are tuples, ints are floats, nothing else converts);
    RecipeError lists every problem."""
    problems = recipe_value_problems(data)
    if problems:
        raise RecipeError(path, problems)
    text = json.dumps(data, default=str)  # TOML dates become strings, which no field takes
    try:
        return recipe_model(registry).model_validate_json(text, strict=True)
    except ValidationError as error:
        raise RecipeError(path, describe_errors(error, registry, data)) from None


def load_recipe(path: Path | str, registry: Registry, overrides: Sequence[str] = ()) -> LoadedRecipe:
    """Read, extend, override and validate one recipe file."""
    path = Path(path)
    raw = load_raw(path)
    try:
        raw = apply_overrides(raw, overrides)
    except ValueError as error:
        raise RecipeError(path, [str(error)]) from None
    return LoadedRecipe(path=path, recipe=validate_recipe(raw, registry, path), raw=raw)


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
