"""Priors: trivial predictors fitted on the training frames' truth, scored beside the model.

A model's numbers mean little without the score of a guess that looks at no image:

- "prior: constant median depth": the median of every scored truth depth of camera 0 at t0;
- "prior: per-row median depth": the median truth depth of each image row (rows without truth
  take the constant median);
- "prior: per-cell majority class": the most frequent BEV class of each cell (ties go to the
  lowest class index; a cell that was only ever ignored predicts 255, which scores as a miss).

Depth priors are fitted on the windows of the stage's ``train_split``, BEV priors on its labelled
training windows (the finetuning stage's chosen labels; every labelled window of the split for a
pretraining stage). Each set is capped at ``MAX_PRIOR_FRAMES`` windows, evenly spaced over the
set in its stable order, so fitting reads a few hundred windows at most and is deterministic.
Depth truth counts where the evaluation scores it: truth > 0 within the field's [near, far].
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader

from letsmap.data.batch import Sample
from letsmap.data.source import DatasetSource, WindowDataset
from letsmap.engine.batches import choose_stage_labels
from letsmap.engine.metrics import DepthRange, scored_depth
from letsmap.palette import BEV_CLASSES, IGNORE_INDEX
from letsmap.recipe import StageRecipe

MAX_PRIOR_FRAMES = 200
CONSTANT_DEPTH, ROW_DEPTH, MAJORITY_CLASS = (
    "prior: constant median depth",
    "prior: per-row median depth",
    "prior: per-cell majority class",
)
PRIOR_PREFIX = "prior: "


@dataclass(frozen=True)
class DepthPriors:
    """The constant and per-row median depth of the training truth, in metres."""

    labels: ClassVar[tuple[str, ...]] = (CONSTANT_DEPTH, ROW_DEPTH)
    median: float
    row_medians: Tensor  # [H] float32
    frames: int  # training windows they were fitted on

    def predictions(self, truth: Tensor) -> dict[str, Tensor]:
        """Each prior's depth maps for a batch of truth ``[B, H, W]`` (only its shape is used)."""
        if truth.shape[-2] != self.row_medians.numel():
            raise ValueError(
                f"depth prior: fitted on images of {self.row_medians.numel()} rows, evaluated on {truth.shape[-2]}"
            )
        rows = self.row_medians.to(truth.device, truth.dtype)[:, None].expand(truth.shape[-2:])
        return {CONSTANT_DEPTH: torch.full_like(truth, self.median), ROW_DEPTH: rows.expand(truth.shape)}


@dataclass(frozen=True)
class BevPrior:
    """The majority class of each BEV cell over the labelled training windows."""

    labels: ClassVar[tuple[str, ...]] = (MAJORITY_CLASS,)
    classes: Tensor  # [R, C] int64, IGNORE_INDEX where a cell was never labelled
    frames: int

    def predictions(self, truth: Tensor) -> dict[str, Tensor]:
        """The prior's class maps for a batch of labels ``[B, R, C]``."""
        if truth.shape[-2:] != self.classes.shape:
            raise ValueError(
                f"BEV prior: fitted on {tuple(self.classes.shape)} maps, evaluated on {tuple(truth.shape[-2:])}"
            )
        return {MAJORITY_CLASS: self.classes.to(truth.device).expand(truth.shape)}


@dataclass(frozen=True)
class Priors:
    """The priors one evaluation scores; either may be missing (no truth of that kind)."""

    depth: DepthPriors | None = None
    bev: BevPrior | None = None

    def note(self) -> str:
        """What the priors were fitted on, for the line under a table."""
        parts = []
        if self.depth is not None:
            parts.append(f"depth priors on {self.depth.frames} training windows")
        if self.bev is not None:
            parts.append(f"the BEV prior on {self.bev.frames} labelled training windows")
        return f"Priors fitted on the training truth: {' and '.join(parts)}." if parts else ""


def fit_depth_priors(depths: Iterable[Tensor], depth_range: DepthRange | None) -> DepthPriors | None:
    """Medians of the scored pixels of truth maps ``[H, W]`` (all the same size); None without any."""
    maps = list(depths)
    if not maps:
        return None
    shapes = {tuple(d.shape) for d in maps}
    if len(shapes) > 1:
        raise ValueError(f"depth prior: training truth comes in several sizes {sorted(shapes)}")
    stacked = torch.stack([d.float().cpu() for d in maps])  # [N, H, W]
    values = torch.where(scored_depth(stacked, depth_range), stacked, torch.nan).numpy()
    if np.isnan(values).all():
        return None
    median = float(np.nanmedian(values))
    by_row = values.transpose(1, 0, 2).reshape(values.shape[1], -1)  # [H, N * W]
    empty = np.isnan(by_row).all(axis=1)
    rows = np.full(by_row.shape[0], median, dtype=np.float32)
    if (~empty).any():
        rows[~empty] = np.nanmedian(by_row[~empty], axis=1)
    return DepthPriors(median=median, row_medians=torch.from_numpy(rows), frames=len(maps))


def fit_bev_prior(labels: Iterable[Tensor], num_classes: int = len(BEV_CLASSES)) -> BevPrior | None:
    """Per-cell majority over class maps ``[R, C]`` (255 ignored); None without any map."""
    maps = list(labels)
    if not maps:
        return None
    stacked = torch.stack([m.long().cpu() for m in maps])  # [N, R, C]
    valid = stacked != IGNORE_INDEX
    one_hot = torch.zeros(num_classes, *stacked.shape, dtype=torch.int64)
    one_hot.scatter_(0, torch.where(valid, stacked, 0)[None], valid[None].long())
    counts = one_hot.sum(1)  # [K, R, C]
    classes = counts.argmax(0)  # the first maximum: ties go to the lowest class index
    classes[counts.sum(0) == 0] = IGNORE_INDEX
    return BevPrior(classes=classes, frames=len(maps))


def spread(ids: Sequence[str], limit: int) -> list[str]:
    """At most ``limit`` ids, evenly spaced over ``ids`` (all of them when there are fewer)."""
    if len(ids) <= limit:
        return list(ids)
    return [ids[(i * len(ids)) // limit] for i in range(limit)]


def _truth(sample: Sample) -> tuple[str, Tensor | None, Tensor | None]:
    """Only the truth of a window travels back from a loader worker: depth of camera 0 at t0, BEV."""
    depth = sample.depth[0, 0] if sample.depth is not None else None
    return sample.sample_id, depth, sample.bev


def fit_priors(
    source: DatasetSource,
    stage: StageRecipe,
    depth: bool,
    bev: bool,
    depth_range: DepthRange | None,
    limit: int = MAX_PRIOR_FRAMES,
) -> Priors:
    """The priors of a stage's evaluation: depth ones if ``depth`` and the data has depth truth, BEV if ``bev``."""
    with torch.random.fork_rng(devices=[]):  # a dataset that draws randomness must not shift the training's
        depth_ids = spread(source.ids(stage.train_split), limit) if depth else []
        if depth_ids and source.window(depth_ids[0]).depth is None:  # this dataset has no depth truth
            depth_ids = []
        bev_ids: list[str] = []
        if bev:
            pool = choose_stage_labels(source, stage).ids if stage.mode == "finetune" else None
            bev_ids = spread(list(pool) if pool is not None else source.labelled_ids(stage.train_split), limit)
        depths, labels = _read_truth(source, depth_ids, bev_ids, stage.num_workers)
    return Priors(depth=fit_depth_priors(depths, depth_range), bev=fit_bev_prior(labels))


def _read_truth(
    source: DatasetSource, depth_ids: list[str], bev_ids: list[str], num_workers: int
) -> tuple[list[Tensor], list[Tensor]]:
    """Depth truth of ``depth_ids`` and BEV labels of ``bev_ids``, each window read once."""
    wanted_depth, wanted_bev = set(depth_ids), set(bev_ids)
    loader = DataLoader(
        WindowDataset(source, list(dict.fromkeys([*depth_ids, *bev_ids]))),
        batch_size=None,
        collate_fn=_truth,
        num_workers=num_workers,
        generator=torch.Generator().manual_seed(0),  # worker seeds must not draw from the training RNG
    )
    depths, labels = [], []
    for sample_id, truth_depth, truth_bev in loader:
        if sample_id in wanted_depth and truth_depth is not None:
            depths.append(truth_depth)
        if sample_id in wanted_bev and truth_bev is not None:
            labels.append(truth_bev)
    return depths, labels
