"""Label split selection: deterministic by seed, nested across percentages, recorded as JSON."""

from __future__ import annotations

import logging

import pytest

from letsmap.builtins.datasets.kitti_odometry import KittiOdometrySource
from letsmap.data.batch import Sample
from letsmap.data.source import DatasetSource, LabelledFrames
from letsmap.data.splits import LabelSplit, choose_fixed, choose_percentage
from letsmap.engine.batches import choose_stage_labels, stage_source, stage_train_ids
from letsmap.recipe import LabelsConfig, StageRecipe

POOL = [f"seq{s};{f:010d}" for s in range(3) for f in range(200)]  # 600 labelled frames


def test_percentage_is_deterministic_and_sized_by_ceiling() -> None:
    first, again = choose_percentage(POOL, 1, seed=0), choose_percentage(list(reversed(POOL)), 1, seed=0)
    assert first == again  # same seed, same set, whatever the pool order
    assert len(first.ids) == 6  # ceil(600 * 1 %)
    assert len(choose_percentage(POOL, 0.1, seed=0).ids) == 1  # ceil(0.6) = at least one frame
    assert len(choose_percentage(POOL, 100, seed=0).ids) == 600
    assert choose_percentage(POOL, 1, seed=1).ids != first.ids  # another random set


def test_percentages_of_one_seed_are_nested() -> None:
    sets = [set(choose_percentage(POOL, p, seed=2).ids) for p in (1, 5, 10, 50, 100)]
    assert all(small < large for small, large in zip(sets, sets[1:], strict=False))


def test_split_record_round_trips_through_json() -> None:
    split = choose_percentage(POOL, 5, seed=1)
    assert LabelSplit.from_json(split.to_json()) == split
    assert '"percentage": 5' in split.to_json() and '"seed": 1' in split.to_json()


def test_fixed_split_keeps_usable_ids_and_counts_the_rest(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        split = choose_fixed(POOL, "train_1", [POOL[3], "seq9;0000000001", POOL[1]])
    assert split.ids == (POOL[1], POOL[3]) and split.fixed_name == "train_1"
    assert "1 of 3 listed ids are not usable" in caplog.text
    with pytest.raises(ValueError, match="none of its"):
        choose_fixed(POOL, "train_x", ["nope;0000000001"])


class _Source:
    """Just the DatasetSource methods label selection uses."""

    def labelled_ids(self, split: str) -> list[str]:
        return POOL if split == "train" else []

    def group(self, sample_id: str) -> str:
        return sample_id.split(";")[0]

    def fixed_split(self, name: str) -> list[str]:
        return POOL[:4]


def _stage(split: str = "train", **labels: object) -> StageRecipe:
    return StageRecipe(name="finetune", mode="finetune", pretext=[{}], train_split=split, labels=LabelsConfig(**labels))


def test_stage_labels_dispatch_on_the_recipe_block() -> None:
    source = _Source()
    assert len(choose_stage_labels(source, _stage(mode="per_group")).ids) == 3
    assert choose_stage_labels(source, _stage(mode="fixed", fixed_name="train_1")).ids == tuple(POOL[:4])
    chosen = choose_stage_labels(source, _stage(mode="fraction", fraction=0.1, set_index=1))
    assert chosen == choose_percentage(POOL, 10, 1)
    with pytest.raises(ValueError, match="no labelled frames"):
        choose_stage_labels(source, _stage(split="val", mode="all"))


def test_pool_frames_reads_the_labelled_frames_and_says_when_a_dataset_cannot() -> None:
    class Windows(DatasetSource):  # labelled windows are a subset of the labelled frames
        def ids(self, split: str) -> list[str]:
            return POOL[:2]

        labelled_ids = ids

        def labelled_frames(self, split: str) -> list[str]:
            return POOL

        group = _Source.group
        fixed_split = _Source.fixed_split

        def window(self, sample_id: str) -> Sample:
            raise AssertionError("pool 'frames' must not read windows")

    stage = _stage(mode="all", pool="frames")
    frames = stage_source(Windows(), stage)
    assert isinstance(frames, LabelledFrames) and stage_train_ids(frames, stage)[0] == sorted(POOL)
    assert stage_source(Windows(), _stage(mode="all")).labelled_ids("train") == POOL[:2]  # pool 'windows'
    without = stage_source(KittiOdometrySource.__new__(KittiOdometrySource), stage)
    with pytest.raises(ValueError, match="KittiOdometrySource cannot read single labelled frames: set labels.pool"):
        without.ids("train")
