"""The built-in label strategies on toy pools: deterministic per seed, random as the fraction mode, spread even in
time, k-center spread out in feature space; the budget, and a split file written and read back."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from letsmap.data.label_strategy import LabelSelectionError, WindowPool, budget_count, checked_selection
from letsmap.data.splits import LabelSplit, LabelSplitError, choose_from_file, choose_percentage
from letsmap.plugin_manager import load_plugins

SEQUENCES = {"a": tuple(f"a;{f:010d}" for f in range(60)), "b": tuple(f"b;{f:010d}" for f in range(40))}
POOL = WindowPool(SEQUENCES)


def strategy(kind: str):
    registry = load_plugins(autoload=False).registry
    return registry.build("label_strategy", registry.spec("label_strategy", kind).config())


def chosen(kind: str, pool: WindowPool, budget: int, seed: int) -> list[str]:
    return list(strategy(kind).select(pool, budget, seed, lambda done, total: None))


@pytest.mark.parametrize("kind", ["random", "spread", "k_center"])
def test_a_strategy_is_deterministic_for_a_seed_and_the_seed_matters(kind: str) -> None:
    pool = WindowPool(SEQUENCES, torch.randn(100, 6, generator=torch.Generator().manual_seed(0)))
    first = chosen(kind, pool, 7, seed=1)
    assert len(set(first)) == 7 and first == chosen(kind, pool, 7, seed=1)
    assert any(chosen(kind, pool, 7, seed=s) != first for s in (2, 3, 4))


@pytest.mark.parametrize(("percentage", "seed"), [(1, 0), (5, 2), (10, 1)])
def test_random_is_the_fraction_modes_set_for_the_same_count_and_seed(percentage: float, seed: int) -> None:
    count, _ = budget_count(f"{percentage}%", len(POOL.ids))
    expected = choose_percentage(list(POOL.ids), 100.0 * (percentage / 100), seed).ids
    assert tuple(sorted(chosen("random", POOL, count, seed))) == expected


def test_spread_takes_evenly_spaced_windows_of_every_sequence_in_proportion() -> None:
    picked = chosen("spread", POOL, 10, seed=0)
    frames = {name: sorted(int(i.split(";")[1]) for i in picked if i.startswith(name)) for name in SEQUENCES}
    assert [len(frames["a"]), len(frames["b"])] == [6, 4]  # 60 : 40 windows
    assert {b - a for a, b in zip(frames["a"], frames["a"][1:], strict=False)} <= {10}  # 60 / 6 apart
    assert {b - a for a, b in zip(frames["b"], frames["b"][1:], strict=False)} <= {10}


def test_spread_shares_a_budget_smaller_than_the_sequences_by_the_seed() -> None:
    pool = WindowPool({f"s{n}": (f"s{n};0", f"s{n};1") for n in range(6)})
    sets = {frozenset(i.split(";")[0] for i in chosen("spread", pool, 3, seed)) for seed in range(8)}
    assert all(len(sequences) == 3 for sequences in sets) and len(sets) > 1  # one per sequence, which ones varies


def test_k_center_takes_one_window_of_each_far_cluster() -> None:
    centres = torch.tensor([[10.0, 0, 0], [0, 10.0, 0], [0, 0, 10.0], [-10.0, 0, 0]])
    noise = 0.1 * torch.randn(100, 3, generator=torch.Generator().manual_seed(0))
    points = centres.repeat_interleave(25, dim=0) + noise  # [100, 3]: windows 25 k .. 25 k + 24 around centre k
    pool = WindowPool(SEQUENCES, points)
    for seed in range(5):
        clusters = {POOL.ids.index(i) // 25 for i in chosen("k_center", pool, 4, seed)}
        assert clusters == {0, 1, 2, 3}
    assert len({POOL.ids.index(i) // 25 for i in chosen("random", pool, 4, 0)}) < 4  # chance clusters together


def test_k_center_never_repeats_a_window_of_duplicate_features() -> None:
    pool = WindowPool(SEQUENCES, torch.ones(100, 4))
    assert len(set(chosen("k_center", pool, 9, seed=0))) == 9


def test_k_center_refuses_a_pool_without_features() -> None:
    with pytest.raises(ValueError, match="no features"):
        chosen("k_center", POOL, 3, seed=0)


@pytest.mark.parametrize(
    ("budget", "count", "percentage"), [("1%", 1, 1.0), ("5%", 5, 5.0), ("0.5%", 1, 0.5), (" 15 ", 15, None)]
)
def test_a_budget_is_a_percentage_counted_as_the_fraction_mode_counts_or_a_count(
    budget: str, count: int, percentage: float | None
) -> None:
    assert budget_count(budget, 100) == (count, percentage)


@pytest.mark.parametrize(
    ("budget", "message"),
    [("101", "more than the 100 training windows"), ("0", "at least one"), ("150%", "in (0, 100]"),
     ("nan%", "in (0, 100]"), ("a few", "a percentage ('1%') or a count")],
)  # fmt: skip
def test_a_bad_budget_is_one_message_naming_it(budget: str, message: str) -> None:
    with pytest.raises(LabelSelectionError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        budget_count(budget, 100)


def test_a_strategy_that_returns_too_few_or_foreign_ids_is_named() -> None:
    with pytest.raises(LabelSelectionError, match="label strategy 'mine' returned 2 distinct ids"):
        checked_selection("mine", POOL, [POOL.ids[0], POOL.ids[0], "elsewhere;1"], 3)


def test_a_split_written_and_read_back_is_the_same_split(tmp_path: Path) -> None:
    ids = tuple(sorted(chosen("spread", POOL, 5, seed=0)))
    split = LabelSplit("selected", len(POOL.ids), ids, percentage=5.0, seed=0, strategy="spread")
    path = tmp_path / "split.json"
    path.write_text(split.to_json(), encoding="utf-8")
    assert choose_from_file(path, list(POOL.ids), list(POOL.ids)) == split


def test_a_split_file_with_ids_outside_the_pool_or_without_labels_is_one_message(tmp_path: Path) -> None:
    path = tmp_path / "split.json"
    path.write_text(LabelSplit("selected", 3, ("a;0000000001", "z;0000000001")).to_json(), encoding="utf-8")
    with pytest.raises(LabelSplitError, match=r"split.json: 1 of its 2 ids are not training windows .*z;0000000001"):
        choose_from_file(path, list(POOL.ids), list(POOL.ids))
    with pytest.raises(LabelSplitError, match=r"split.json: 1 of its 2 ids have no BEV label"):
        choose_from_file(path, [*POOL.ids, "z;0000000001"], list(POOL.ids))
    path.write_text('{"ids": 3}', encoding="utf-8")
    with pytest.raises(LabelSplitError, match="split.json: not a label split"):
        choose_from_file(path, list(POOL.ids), list(POOL.ids))
