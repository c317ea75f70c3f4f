"""``letsmap labels select``: a label split chosen by a strategy from a recipe's training windows, before any label.

The pool is every training window of the finetuning stage's split, labelled or not: the question is which
windows to send to the annotators. No label is read: the windows come from ``DatasetSource.ids`` and, for a
strategy that reads features, their images from ``unlabelled_window`` (camera 0 at t0), encoded by the recipe's
model restored from a pretrained checkpoint. The split is written in the format of a run's ``labels/*.json``
and read back by a finetuning stage with ``labels = { mode = "file", path = ... }``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from letsmap.capabilities import Pathway
from letsmap.data.label_strategy import (
    LabelSelectionError,
    LabelStrategy,
    SelectionProgress,
    WindowPool,
    budget_count,
    checked_selection,
)
from letsmap.data.source import DatasetSource
from letsmap.data.splits import LabelSplit
from letsmap.engine.checkpoint import load_checkpoint
from letsmap.engine.distributed import pick_device
from letsmap.engine.offline import restore_model
from letsmap.engine.progress import task_progress
from letsmap.engine.runner import letsmap_builders
from letsmap.plugin_manager import LoadedPlugins
from letsmap.recipe import StageRecipe, apply_overrides

ENCODE_BATCH = 8  # windows encoded at once


def selection_stage(recipe: Any, stage_name: str | None) -> StageRecipe:
    """The finetuning stage whose labels are chosen: ``stage_name``, or the recipe's last finetuning stage."""
    finetuning = [stage.name for stage in recipe.stages if stage.mode == "finetune"]
    if not finetuning:
        raise LabelSelectionError(f"recipe '{recipe.name}' has no finetuning stage whose labels could be chosen")
    name = stage_name if stage_name is not None else finetuning[-1]
    if name not in finetuning:
        raise LabelSelectionError(f"--stage {name!r}: not a finetuning stage of recipe '{recipe.name}' ({finetuning})")
    stage = next(stage for stage in recipe.stages if stage.name == name)
    if stage.labels.pool == "frames":
        raise LabelSelectionError(
            f"stage '{name}': labels.pool = 'frames' draws from the frames that have a label already; select from "
            "the windows (labels.pool = 'windows')"
        )
    return stage


def window_pool(source: DatasetSource, split: str) -> WindowPool:
    """Every window of ``split``, grouped by sequence in the source's (time) order; no label read."""
    sequences: dict[str, list[str]] = {}
    for sample_id in source.ids(split):
        sequences.setdefault(source.group(sample_id), []).append(sample_id)
    return WindowPool({name: tuple(ids) for name, ids in sequences.items()})


@torch.inference_mode()  # no graph: every window's activations would otherwise stay alive
def pooled_features(
    model: Any, source: DatasetSource, ids: tuple[str, ...], pathway: Pathway, device: torch.device,
    progress: SelectionProgress,
) -> Tensor:
    """``[N, C]``: the ``pathway`` adapter's features of each window's camera-0 image at t0, mean over the image."""
    rows = []
    for start in range(0, len(ids), ENCODE_BATCH):
        chunk = ids[start : start + ENCODE_BATCH]
        images = torch.stack([source.unlabelled_window(i).images[0, 0] for i in chunk]).to(device)  # [B, 3, H, W]
        features = model.pathway_features(images)[pathway]  # [B, C, h, w]
        rows.append(features.float().mean(dim=(2, 3)).cpu())  # [B, C]
        progress(start + len(chunk), len(ids))
    return torch.cat(rows)


def encoder(recipe: Any, plugins: LoadedPlugins, checkpoint: Path, pathway: Pathway) -> tuple[Any, torch.device]:
    """The recipe's model with the checkpoint's weights (all of them: a checkpoint of another recipe is refused)."""
    if getattr(recipe.model, pathway) is None:
        raise LabelSelectionError(f"recipe '{recipe.name}': model.{pathway} is not set, and its features are read")
    device = pick_device(recipe.runtime.device, 0)
    model = restore_model(recipe, load_checkpoint(checkpoint, device), plugins, letsmap_builders(), device)
    return model, device


def select_labels(
    recipe: Any,
    plugins: LoadedPlugins,
    kind: str,
    budget: str,
    seed: int,
    checkpoint: Path | None = None,
    stage_name: str | None = None,
    show_progress: bool = True,
    options: Sequence[str] = (),
) -> LabelSplit:
    """The split strategy ``kind`` (its config fields set by ``options``, ``key=value`` as ``--set`` reads them)
    chooses with ``budget`` (``'1%'`` or ``'15'``) and ``seed`` from the training windows of the stage;
    ``checkpoint`` is read only by a strategy that reads features."""
    registry = plugins.registry
    spec = registry.spec("label_strategy", kind)
    try:
        config = spec.config.model_validate(apply_overrides({"kind": kind}, list(options)))
    except ValueError as error:  # a malformed option, or a value the strategy's config refuses (pydantic's too)
        raise LabelSelectionError(f"--option for strategy '{kind}': {error}") from None
    strategy: LabelStrategy = registry.build("label_strategy", config)
    if strategy.features is not None and checkpoint is None:
        raise LabelSelectionError(
            f"--strategy {kind} reads the {strategy.features} pathway's features: pass --checkpoint, a pretrained "
            "checkpoint of this recipe"
        )
    stage = selection_stage(recipe, stage_name)
    source = registry.build("dataset", recipe.data)
    pool = window_pool(source, stage.train_split)
    if not pool.ids:
        raise LabelSelectionError(
            f"recipe '{recipe.name}', stage '{stage.name}': split '{stage.train_split}' has no training windows to "
            "choose from (too few frames for data.timesteps?)"
        )
    count, percentage = budget_count(budget, len(pool.ids))
    if strategy.features is not None:
        model, device = encoder(recipe, plugins, checkpoint, strategy.features)
        with task_progress(f"encode {len(pool.ids)} windows", show_progress) as progress:
            features = pooled_features(model, source, pool.ids, strategy.features, device, progress)
        pool = WindowPool(pool.sequences, features)
    with task_progress(f"select {kind}", show_progress) as progress:
        chosen = strategy.select(pool, count, seed, progress)
    ids = checked_selection(kind, pool, chosen, count)
    return LabelSplit("selected", len(pool.ids), ids, percentage=percentage, seed=seed, strategy=kind)
