"""Which windows a stage trains and evaluates on, and the exact order its batches come in.

The order is a pure function of (seed, stage index, epoch), so a resumed run skips the
batches it has already seen and continues with the same ones an uninterrupted run would see.
The recipe's ``batch_size`` is global: each of the ``world_size`` ranks takes an equal slice of
every global batch, so a multi-process run sees the same samples per step as one process.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import DataLoader

from letsmap.data.batch import Batch, collate
from letsmap.data.source import DatasetSource, LabelledFrames, WindowDataset
from letsmap.data.splits import LabelSplit, choose_fixed, choose_from_file, choose_one_per_group, choose_percentage
from letsmap.recipe import StageRecipe


def stage_source(source: DatasetSource, stage: StageRecipe) -> DatasetSource:
    """What a stage reads: the windows of the data section, or, for finetuning with ``labels.pool = 'frames'``,
    the labelled frames alone (camera 0 at t0), the same for every data window and camera list."""
    if stage.mode == "finetune" and stage.labels.pool == "frames":
        return LabelledFrames(source)
    return source


def choose_stage_labels(source: DatasetSource, stage: StageRecipe) -> LabelSplit:
    """The labelled training windows of a finetuning stage, as its ``labels`` section says.

    The random set is drawn with seed ``labels.seed + labels.set_index`` (sets 0, 1, 2 = the
    paper's three random sets); for one seed, smaller fractions are subsets of larger ones. Mode
    'file' reads a split ``letsmap labels select`` wrote, each of its ids a labelled training window.
    """
    labels = stage.labels
    pool = source.labelled_ids(stage.train_split)
    if labels.mode == "file":
        return choose_from_file(labels.path, source.ids(stage.train_split), pool)
    if labels.mode == "all":
        return choose_percentage(pool, 100.0, labels.seed)
    if labels.mode == "fraction":
        return choose_percentage(pool, 100.0 * labels.fraction, labels.seed + labels.set_index)
    if labels.mode == "per_group":
        return choose_one_per_group(pool, source.group, labels.seed + labels.set_index)
    if labels.fixed_name is None:
        raise ValueError(f"stage '{stage.name}': labels.mode = 'fixed' needs labels.fixed_name (e.g. 'train_1')")
    return choose_fixed(pool, labels.fixed_name, source.fixed_split(labels.fixed_name))


def stage_train_ids(source: DatasetSource, stage: StageRecipe) -> tuple[list[str], LabelSplit | None]:
    """Pretraining sees every window of its split (no labels); finetuning the chosen labelled ones."""
    if stage.mode == "pretrain":
        return source.ids(stage.train_split), None
    split = choose_stage_labels(source, stage)
    return list(split.ids), split


def stage_val_ids(source: DatasetSource, stage: StageRecipe) -> list[str]:
    """Evaluation windows: the labelled ones for finetuning (mIoU needs labels), all for pretraining."""
    if stage.val_split is None:
        return []
    return source.labelled_ids(stage.val_split) if stage.mode == "finetune" else source.ids(stage.val_split)


class EpochOrder:
    """Global batches of a stage: a seeded permutation per epoch, the incomplete last step dropped.

    One optimiser step takes ``accumulate`` consecutive global batches of the permutation; each rank
    gives its slice of the step's windows as ``accumulate`` micro-batches, so k micro-batches of batch b
    hold the windows of one step of batch k x b.
    """

    def __init__(
        self, count: int, global_batch: int, world_size: int, rank: int, seed: int, accumulate: int = 1
    ) -> None:
        if global_batch % world_size:
            raise ValueError(f"batch_size {global_batch} is not divisible by the {world_size} processes")
        if count < global_batch * accumulate:
            raise ValueError(
                f"{count} training windows are fewer than one optimiser step's {global_batch} x {accumulate}"
            )
        self.count, self.global_batch, self.accumulate, self.seed = count, global_batch, accumulate, seed
        self.world_size, self.rank = world_size, rank
        self.steps_per_epoch = count // (global_batch * accumulate)

    def permutation(self, epoch: int) -> torch.Tensor:
        generator = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        return torch.randperm(self.count, generator=generator)

    def rank_batches(self, epoch: int, skip: int = 0) -> list[list[int]]:
        """This rank's index lists (``accumulate`` micro-batches per step) for the steps ``skip..`` of ``epoch``."""
        order = self.permutation(epoch).tolist()
        per_rank = self.global_batch // self.world_size
        step_windows = self.global_batch * self.accumulate
        mine = per_rank * self.accumulate  # this rank's windows of one step
        batches = []
        for b in range(skip, self.steps_per_epoch):
            start = b * step_windows + self.rank * mine
            batches += [order[start + i * per_rank : start + (i + 1) * per_rank] for i in range(self.accumulate)]
        return batches


def train_batches(
    source: DatasetSource, ids: list[str], order: EpochOrder, start_step: int, num_workers: int, pin: bool
) -> Iterator[Batch]:
    """Micro-batches from optimiser step ``start_step`` on, epoch after epoch, without end (augmented per epoch)."""
    epoch, skip = divmod(start_step, order.steps_per_epoch)
    while True:
        loader = DataLoader(
            WindowDataset(source, ids, augment_seed=order.seed * 100_003 + epoch),
            batch_sampler=order.rank_batches(epoch, skip),
            collate_fn=collate,
            num_workers=num_workers,
            pin_memory=pin,
            generator=torch.Generator().manual_seed(order.seed * 100_003 + epoch),  # not the global RNG
        )
        yield from loader
        epoch, skip = epoch + 1, 0


def eval_batches(
    source: DatasetSource, ids: list[str], batch_size: int, world_size: int, rank: int, num_workers: int
) -> DataLoader:
    """This rank's share of the evaluation windows (every window exactly once over all ranks).

    Each batch takes windows spread over the share (with two validation towns, one of each), so the
    first batch, which the pictures show, is not two neighbouring frames of one street.
    """
    mine = ids[rank::world_size]
    per_rank = max(1, batch_size // world_size)
    step = max(1, len(mine) // per_rank)
    order = [j for i in range(step) for j in range(i, len(mine), step)]  # 0, step, 2 step, ..., 1, step + 1, ...
    batches = [order[i : i + per_rank] for i in range(0, len(order), per_rank)]
    return DataLoader(
        WindowDataset(source, mine),
        batch_sampler=batches,
        collate_fn=collate,
        num_workers=num_workers,
        generator=torch.Generator().manual_seed(0),  # worker seeds must not draw from the training RNG
    )
