"""Everything a run can check before it writes anything; ``recipe validate`` and ``recipe run`` share it.

Schema validation (``letsmap.recipe``) checks fields one at a time; these checks read several
sections together, build the model on the meta device (no memory, no weights read) and, where
the data is on disk, count the training windows. Each problem names the recipe field it is about.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from letsmap.backbone import Backbone, output_problems
from letsmap.data.batch import Sample
from letsmap.data.source import DatasetSource
from letsmap.data.splits import LabelSplitError, read_split_file
from letsmap.engine.batches import stage_source, stage_train_ids
from letsmap.engine.capability_check import capability_problems
from letsmap.engine.checkpoint import read_meta
from letsmap.engine.distributed import NO_CUDA
from letsmap.errors import LetsMapError
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.model import grid_spec
from letsmap.recipe import StageRecipe
from letsmap.registry import Registry

ModelFactory = Callable[[Any, Registry], nn.Module]
BYTES_PER_VALUE = 4  # float32 voxel features
GIB = 2**30


class RecipeRunError(LetsMapError, ValueError):
    """A recipe that validates but cannot run as written (checked before anything is written)."""


def prefix_match(name: str, prefixes: Sequence[str]) -> bool:
    """``name`` is one of ``prefixes`` or lies under one (``heads.bev`` matches ``heads.bev.conv.weight``)."""
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def unmatched_trainable(model: nn.Module, prefixes: Sequence[str]) -> str | None:
    """What is wrong with a ``trainable`` list whose prefixes match no parameter of ``model`` (None: nothing)."""
    names = [n for n, _ in model.named_parameters()]
    unmatched = [p for p in prefixes if not any(prefix_match(n, [p]) for n in names)]
    if not unmatched:
        return None
    modules = sorted({".".join(n.split(".")[:2]) for n in names})
    return f"trainable prefixes {unmatched} match no parameter; modules with parameters: {modules}"


def stage_problems(recipe: Any) -> list[str]:
    """Stage names, lengths, ``init_from``, a label split file and ``loss_weights``."""
    problems = []
    names = [s.name for s in recipe.stages]
    for index, stage in enumerate(recipe.stages):
        where = f"stages.{index} ('{stage.name}')"
        if names.count(stage.name) > 1:
            problems.append(f"{where}: stage names must be unique")
        if stage.steps is None and stage.epochs is None:
            problems.append(f"{where}: set 'epochs' or 'steps'")
        if stage.init_from is not None:
            problems += _init_from_problems(where, stage.init_from, names[:index], names)
        if stage.mode == "finetune" and stage.labels.mode == "file":
            try:
                read_split_file(stage.labels.path)
            except LabelSplitError as error:
                problems.append(f"{where}.labels.path: {error}")
        kinds = {p.kind for p in stage.pretext}
        for kind in stage.loss_weights:
            if kind not in kinds:
                problems.append(f"{where}: loss_weights names '{kind}', not a pretext of this stage ({sorted(kinds)})")
    return problems


def _init_from_problems(where: str, init_from: str, earlier: list[str], names: list[str]) -> list[str]:
    """``init_from`` is an earlier stage, or a checkpoint file whose metadata reads."""
    if init_from in earlier:
        return []
    if init_from in names:
        return [f"{where}.init_from: '{init_from}' must be an earlier stage"]
    if not Path(init_from).is_file():
        return [f"{where}.init_from: '{init_from}' is neither an earlier stage nor a checkpoint file"]
    try:
        read_meta(Path(init_from))
    except (LetsMapError, OSError, ValueError) as error:
        return [f"{where}.init_from: {error}"]
    return []


def model_problems(recipe: Any, registry: Registry, build_model: ModelFactory) -> list[str]:
    """The voxel grid (whole voxels, memory within ``runtime.voxel_memory_gib``) and the model built on meta."""
    grid = None
    if recipe.model.voxel_grid is not None:
        try:
            grid = grid_spec(recipe.model.voxel_grid)
        except ValueError as error:
            return [f"model.{error}"]
    try:  # weights files are read and matched key by key; copying them into meta tensors is the no-op torch warns of
        with torch.device("meta"), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*copying from a non-meta parameter", category=UserWarning)
            model = build_model(recipe.model, registry)
    except Exception as error:  # noqa: BLE001 - whatever stops the build, the run would stop there too
        return [f"model: cannot be built ({type(error).__name__}): {error}"]
    problems = backbone_problems(recipe, registry, model) + _task_problems(recipe, registry, model)
    for index, stage in enumerate(recipe.stages):
        problem = unmatched_trainable(model, stage.trainable) if stage.trainable is not None else None
        if problem is not None:
            problems.append(f"stages.{index}.trainable: {problem}")
        if stage.feature_cache and not getattr(model.backbone, "frozen", False):
            problems.append(
                f"stages.{index}.feature_cache: the backbone's encoder trains (model.backbone.frozen is not true), so "
                f"its features change every step: set model.backbone.frozen = true or stages.{index}.feature_cache = "
                "false"
            )
    lifting = getattr(model, "lifting", None)
    if grid is None or lifting is None:
        return problems
    batch = max(stage.batch_size for stage in recipe.stages)
    estimate = math.prod(grid.shape) * lifting.out_channels * batch * BYTES_PER_VALUE / GIB
    limit = recipe.runtime.voxel_memory_gib
    if estimate > limit:
        return problems + [
            f"model.voxel_grid: {grid.ny} x {grid.nz} x {grid.nx} voxels x {lifting.out_channels} channels x batch "
            f"{batch} need about {estimate:.3g} GiB for one voxel tensor, over runtime.voxel_memory_gib = {limit}: "
            "use a larger voxel_size or smaller ranges, or raise runtime.voxel_memory_gib"
        ]
    return problems


def backbone_problems(recipe: Any, registry: Registry, model: nn.Module) -> list[str]:
    """The meta-built backbone's maps against its ``channels`` (what the adapters are built for) and the channels its
    capabilities declare, named by the plugin: a mismatch would stop the run in the first adapter."""
    backbone = getattr(model, "backbone", None)
    if not isinstance(backbone, Backbone):
        return []
    config = recipe.model.backbone
    entry = registry.get("backbone", config.kind)
    where = f"model.backbone ('{config.kind}', plugin {entry.provider})"
    return [f"{where}: {problem}" for problem in output_problems(backbone, entry.spec.capabilities, config)]


def _meta_task(registry: Registry, config: Any) -> nn.Module:
    """The pretext task of ``config`` built on the meta device (no weights allocated), to ask it about a recipe."""
    with torch.device("meta"):
        return registry.build("pretext", config)


def _task_problems(recipe: Any, registry: Registry, model: nn.Module) -> list[str]:
    """What each pretext task says about the built model (``PretextTask.problems``)."""
    problems = []
    for index, stage in enumerate(recipe.stages):
        for position, config in enumerate(stage.pretext):
            task = _meta_task(registry, config)
            for problem in getattr(task, "problems", lambda model: [])(model):
                problems.append(f"stages.{index}.pretext.{position} ('{config.kind}'): {problem}")
    return problems


def runtime_problems(recipe: Any, registry: Registry) -> list[str]:
    """The device ``runtime.device`` asks for is there; no two loggers write the same place of the run folder
    (their capability ``writes``: two tensorboard loggers would write two event files of every record)."""
    no_device = recipe.runtime.device == "cuda" and not torch.cuda.is_available()
    problems = [f"runtime.device: {NO_CUDA}"] if no_device else []
    writers: dict[str, int] = {}
    for index, config in enumerate(recipe.runtime.loggers):
        place = registry.spec("logger", config.kind).capabilities.get("writes")
        if place is not None and place in writers:
            problems.append(f"runtime.loggers.{index}: '{config.kind}' writes {place} as runtime.loggers."
                            f"{writers[place]} does; list each such logger once")  # fmt: skip
        writers.setdefault(place, index)
    return problems


def process_problems(recipe: Any, processes: int) -> list[str]:
    """Each stage's global ``batch_size`` splits evenly over the ``processes`` of a DDP run."""
    return [
        f"stages.{index} ('{stage.name}').batch_size: {stage.batch_size} does not split evenly over {processes} "
        f"processes (--nproc): make it a multiple of {processes}"
        for index, stage in enumerate(recipe.stages)
        if stage.batch_size % processes
    ]


def run_problems(recipe: Any, registry: Registry, build_model: ModelFactory, processes: int = 1) -> list[str]:
    """Every problem found without reading the data, for a run in ``processes`` processes."""
    problems = stage_problems(recipe) + runtime_problems(recipe, registry) + process_problems(recipe, processes)
    return problems + capability_problems(recipe, registry) + model_problems(recipe, registry, build_model)


def check_label_extent(source: DatasetSource, grid: VoxelGridSpec | None) -> None:
    """The BEV labels must cover the voxel grid's footprint (to half a label pixel), or nothing pairs a
    label cell with the voxel above it: heads and losses resize predictions to the label raster."""
    labels = source.bev_extent()
    if labels is None or grid is None:
        return
    footprint = grid.bev_spec()
    edges = ((labels.x_min, footprint.x_min), (labels.x_max, footprint.x_max),
             (labels.z_min, footprint.z_min), (labels.z_max, footprint.z_max))  # fmt: skip
    if all(abs(a - b) <= 0.5 * labels.resolution for a, b in edges):
        return
    raise RecipeRunError(
        f"data: the BEV labels cover x {labels.x_min:.3f}..{labels.x_max:.3f} m, z {labels.z_min:.3f}.."
        f"{labels.z_max:.3f} m ({labels.cols} x {labels.rows} px of {labels.resolution:g} m, from data.bev and "
        f"the label metadata) but model.voxel_grid covers x {footprint.x_min:.3f}..{footprint.x_max:.3f} m, "
        f"z {footprint.z_min:.3f}..{footprint.z_max:.3f} m ({footprint.cols} x {footprint.rows} voxels of "
        f"{footprint.resolution:g} m): make data.bev (resolution, crop) and model.voxel_grid (x_range, z_range) "
        "describe the same area"
    )


def data_problems(recipe: Any, source: DatasetSource, registry: Registry) -> list[str]:
    """The labels cover the voxel grid; each stage has a batch of training windows (labelled ones in finetuning),
    whose first window carries the truth its pretexts require; a feature cache sees unaugmented pixels."""
    problems = []
    try:
        check_label_extent(source, grid_spec(recipe.model.voxel_grid) if recipe.model.voxel_grid else None)
    except RecipeRunError as error:
        problems.append(str(error))
    augmented = source.augmentation is not None and source.augmentation.active
    for index, stage in enumerate(recipe.stages):
        where = f"stages.{index} ('{stage.name}')"
        if stage.feature_cache and augmented:
            problems.append(
                f"stages.{index}.feature_cache: data.augment changes the pixels of the training images (colour jitter "
                "or horizontal flip), so no image is encoded twice the same: turn data.augment off or set "
                f"stages.{index}.feature_cache = false"
            )
        try:
            ids, _ = stage_train_ids(stage_source(source, stage), stage)
        except (LetsMapError, ValueError) as error:
            problems.append(f"{where}: {error}")
            continue
        step_windows = stage.batch_size * stage.accumulate
        if len(ids) < step_windows:
            what = "labelled training windows" if stage.mode == "finetune" else "training windows"
            size = f"{stage.batch_size}" + (f" x accumulate {stage.accumulate}" if stage.accumulate > 1 else "")
            problems.append(f"{where}.batch_size: {size} is more than the {len(ids)} {what}: lower it or label more")
            continue
        first = stage_source(source, stage).window(ids[0])
        problems += window_problems(index, stage, first, registry, recipe.data.kind)
    return problems


def window_problems(index: int, stage: StageRecipe, sample: Sample, registry: Registry, dataset: str) -> list[str]:
    """What a stage's pretexts require of its first window that it lacks. The truths (``Requires.truth``): a
    dataset kind declares what it can provide, its settings decide what a window carries (``data.fv_window``). Truths
    that are no field of ``Sample`` are a plugin's own and are not checked here. Likewise the images a window
    must hold (``Requires.images``): a finetuning stage's single labelled frames (``labels.pool = "frames"``)
    have one, which a loss between views cannot use; the timesteps (``Requires.timesteps``); and what each task
    says of the window's image size (``PretextTask.image_problems``)."""
    problems = []
    timesteps = sample.images.shape[0]
    held = timesteps * sample.images.shape[1]  # timesteps x cameras
    for position, config in enumerate(stage.pretext):
        needs = registry.spec("pretext", config.kind).requirements(config)
        where = f"stages.{index}.pretext.{position} ('{config.kind}')"
        for truth in needs.truth:
            if hasattr(sample, truth) and getattr(sample, truth) is None:
                problems.append(
                    f"{where} needs {truth} truth, but the windows of data ('{dataset}') carry none as configured "
                    f"(is data.{truth} off?)"
                )
        if held < needs.images:
            problems.append(
                f"{where} needs windows of {needs.images} images, but this stage's hold {held} (data.cameras x "
                f"data.timesteps; stages.{index}.labels.pool = 'frames' gives single frames)"
            )
        if timesteps < needs.timesteps:
            problems.append(f"{where} needs windows of {needs.timesteps} timesteps as configured, but this stage's "
                            f"hold {timesteps} (data.timesteps)")
        size = (sample.images.shape[-2], sample.images.shape[-1])
        task = _meta_task(registry, config)
        problems += [f"{where}: {problem}" for problem in getattr(task, "image_problems", lambda size: [])(size)]
    return problems


def recipe_problems(recipe: Any, registry: Registry, build_model: ModelFactory, with_data: bool) -> list[str]:
    """What ``recipe run`` refuses before training: ``run_problems``, then (``with_data``, and only when those
    pass) ``data_problems`` of the dataset read or generated; a dataset that cannot be read is one problem."""
    problems = run_problems(recipe, registry, build_model)
    if with_data and not problems:
        try:
            problems = data_problems(recipe, registry.build("dataset", recipe.data), registry)
        except (LetsMapError, ValueError) as error:
            problems = [f"data: {error}"]
    return problems


def check_runnable(recipe: Any, registry: Registry, build_model: ModelFactory, processes: int = 1) -> None:
    """Raise RecipeRunError listing every problem ``run_problems`` finds."""
    problems = run_problems(recipe, registry, build_model, processes)
    if problems:
        raise RecipeRunError("\n".join(problems))
