"""Which labelled training frames finetuning may use, chosen reproducibly and recorded per run.

Three ways, as in the paper: a percentage of the labelled frames drawn from a seed (Tab. 3 uses
1/5/10/50/100 % with 3 random sets, i.e. seeds 0, 1, 2), one sample per scene (nuScenes), or a
split file shipped with the labels (SkyEye's ``train_<p>.txt``, Tab. S4).

Nesting: for one seed, the pool (sorted) is permuted once and a percentage takes a prefix of
that permutation, so with the same seed 1 % is a subset of 5 % is a subset of 10 % ... Sets of
different seeds are independent draws.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LabelSplit:
    """The labelled ids a run trains on and how they were chosen (written into the run output)."""

    method: Literal["percentage", "one_per_group", "fixed"]
    pool_size: int  # labelled frames available before choosing
    ids: tuple[str, ...]
    percentage: float | None = None
    seed: int | None = None
    fixed_name: str | None = None

    def to_json(self) -> str:
        record = asdict(self)
        record["ids"] = list(self.ids)
        return json.dumps(record, indent=1)

    @classmethod
    def from_json(cls, text: str) -> LabelSplit:
        record = json.loads(text)
        record["ids"] = tuple(record["ids"])
        return cls(**record)


def _permutation(pool: list[str], seed: int) -> list[str]:
    ordered = sorted(set(pool))
    order = np.random.default_rng(seed).permutation(len(ordered))
    return [ordered[i] for i in order]


def choose_percentage(pool: list[str], percentage: float, seed: int) -> LabelSplit:
    """``ceil(p/100 * n)`` ids (at least 1) as a prefix of the seed's permutation (nested)."""
    if not 0 < percentage <= 100:
        raise ValueError(f"label percentage must be in (0, 100], got {percentage}")
    if not pool:
        raise ValueError("no labelled frames to choose from: is the BEV label root configured?")
    count = max(1, math.ceil(len(set(pool)) * percentage / 100))
    chosen = _permutation(pool, seed)[:count]
    return LabelSplit("percentage", len(set(pool)), tuple(sorted(chosen)), percentage=percentage, seed=seed)


def choose_one_per_group(pool: list[str], group_of: Callable[[str], str], seed: int) -> LabelSplit:
    """One id per group (scene), the first of that group in the seed's permutation."""
    if not pool:
        raise ValueError("no labelled frames to choose from: is the BEV label root configured?")
    chosen: dict[str, str] = {}
    for sample_id in _permutation(pool, seed):
        chosen.setdefault(group_of(sample_id), sample_id)
    return LabelSplit("one_per_group", len(set(pool)), tuple(sorted(chosen.values())), seed=seed)


def choose_fixed(pool: list[str], name: str, listed: list[str]) -> LabelSplit:
    """The ids of a split file that are in the pool; the others are counted in the log."""
    available = set(pool)
    kept = [i for i in dict.fromkeys(listed) if i in available]
    if len(kept) < len(set(listed)):
        log.warning(
            "fixed split %s: %d of %d listed ids are not usable labelled windows and are skipped",
            name, len(set(listed)) - len(kept), len(set(listed)),
        )
    if not kept:
        raise ValueError(f"fixed split {name}: none of its {len(listed)} ids is a usable labelled window")
    return LabelSplit("fixed", len(available), tuple(sorted(kept)), fixed_name=name)
