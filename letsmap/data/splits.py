"""Which labelled training frames finetuning may use, chosen reproducibly and recorded per run.

Three ways, as in the paper: a percentage of the labelled frames drawn from a seed (Tab. 3 uses
1/5/10/50/100 % with 3 random sets, i.e. seeds 0, 1, 2), one sample per scene (nuScenes), or a
split file shipped with the labels (SkyEye's ``train_<p>.txt``, Tab. S4); and a fourth: a split that
``letsmap labels select`` wrote, read back from its JSON file (``choose_from_file``).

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
from pathlib import Path
from typing import Literal

import numpy as np

from letsmap.errors import LetsMapError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LabelSplit:
    """The labelled ids a run trains on and how they were chosen (written into the run output)."""

    method: Literal["percentage", "one_per_group", "fixed", "selected"]
    pool_size: int  # labelled frames available before choosing (for 'selected': the candidate windows)
    ids: tuple[str, ...]
    percentage: float | None = None
    seed: int | None = None
    fixed_name: str | None = None
    strategy: str | None = None  # for 'selected': the label_strategy kind that chose the ids

    def to_json(self) -> str:
        record = asdict(self)
        record["ids"] = list(self.ids)
        return json.dumps(record, indent=1)

    @classmethod
    def from_json(cls, text: str) -> LabelSplit:
        record = json.loads(text)
        record["ids"] = tuple(record["ids"])
        return cls(**record)


class LabelSplitError(LetsMapError):
    """A label split file that cannot be read, or whose ids are not labelled training windows of the stage."""


def seeded_order(pool: list[str], seed: int) -> list[str]:
    """The distinct ids of ``pool`` in the seed's random order (independent of the order of ``pool``)."""
    ordered = sorted(set(pool))
    order = np.random.default_rng(seed).permutation(len(ordered))
    return [ordered[i] for i in order]


def label_count(pool_size: int, percentage: float) -> int:
    """How many of ``pool_size`` ids ``percentage`` % labels: ``ceil(p/100 * n)``, at least 1."""
    return max(1, math.ceil(pool_size * percentage / 100))


def choose_percentage(pool: list[str], percentage: float, seed: int) -> LabelSplit:
    """``ceil(p/100 * n)`` ids (at least 1) as a prefix of the seed's permutation (nested)."""
    if not 0 < percentage <= 100:
        raise ValueError(f"label percentage must be in (0, 100], got {percentage}")
    if not pool:
        raise ValueError("no labelled frames to choose from: is the BEV label root configured?")
    chosen = seeded_order(pool, seed)[: label_count(len(set(pool)), percentage)]
    return LabelSplit("percentage", len(set(pool)), tuple(sorted(chosen)), percentage=percentage, seed=seed)


def choose_one_per_group(pool: list[str], group_of: Callable[[str], str], seed: int) -> LabelSplit:
    """One id per group (scene), the first of that group in the seed's permutation."""
    if not pool:
        raise ValueError("no labelled frames to choose from: is the BEV label root configured?")
    chosen: dict[str, str] = {}
    for sample_id in seeded_order(pool, seed):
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


def read_split_file(path: Path) -> LabelSplit:
    """The label split a JSON file holds (``labels/*.json`` of a run, or ``letsmap labels select --out``)."""
    try:
        return LabelSplit.from_json(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LabelSplitError(f"{path}: label split file not found (write one with 'letsmap labels select')") from None
    except OSError as error:
        raise LabelSplitError(f"{path}: cannot read the label split ({error.strerror or error})") from None
    except (json.JSONDecodeError, UnicodeDecodeError, TypeError, KeyError, AttributeError) as error:
        raise LabelSplitError(f"{path}: not a label split ({type(error).__name__}: {error})") from None


def choose_from_file(path: Path, windows: list[str], labelled: list[str]) -> LabelSplit:
    """The split of the file at ``path``, as written, once every id is one of ``windows`` (the stage's training
    windows) and ``labelled``; otherwise one error naming the file and the first ids that are not."""
    split = read_split_file(path)
    if not split.ids:
        raise LabelSplitError(f"{path}: the split lists no ids")
    known, has_label = set(windows), set(labelled)
    unknown = [i for i in split.ids if i not in known]
    if unknown:
        raise LabelSplitError(
            f"{path}: {len(unknown)} of its {len(split.ids)} ids are not training windows of this stage (e.g. "
            f"{', '.join(unknown[:3])}): was it selected for another recipe's data or split?"
        )
    unlabelled = [i for i in split.ids if i not in has_label]
    if unlabelled:
        raise LabelSplitError(
            f"{path}: {len(unlabelled)} of its {len(split.ids)} ids have no BEV label (e.g. "
            f"{', '.join(unlabelled[:3])}): label them, or select again"
        )
    return split
