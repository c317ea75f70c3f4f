"""The contract of the ``label_strategy`` slot: which windows of an unlabelled pool to send to the annotators.

A strategy receives the candidate windows of a finetuning stage's training split, grouped by sequence in time
order, with one feature vector per window when it asks for them (the mean-pooled adapter features of one pathway
of a pretrained model), a budget (a count) and a seed, and returns the ids to label, the same ones for the same
seed. It never sees a label: ``letsmap labels select`` reads the windows' images only
(``DatasetSource.unlabelled_window``) and checks what a strategy returns (``checked_selection``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from torch import Tensor

from letsmap.capabilities import Pathway
from letsmap.data.splits import label_count
from letsmap.errors import LetsMapError

SelectionProgress = Callable[[int, int], None]  # (done, total): a strategy reports its progress through it


class LabelSelectionError(LetsMapError):
    """A selection that cannot be made as asked: the budget, the pool, or what a strategy returned."""


@dataclass(frozen=True)
class WindowPool:
    """The candidate windows: ids per sequence in time order, and optionally one feature row per window."""

    sequences: Mapping[str, tuple[str, ...]]  # sequence -> its window ids in time order
    features: Tensor | None = None  # [N, F] float32, row i describes ids[i]

    def __post_init__(self) -> None:
        if self.features is not None and self.features.shape[0] != len(self.ids):
            raise ValueError(f"{self.features.shape[0]} feature rows for {len(self.ids)} windows")

    @property
    def ids(self) -> tuple[str, ...]:
        """Every window id, sequence after sequence, each in time order."""
        return tuple(sample_id for ids in self.sequences.values() for sample_id in ids)


class LabelStrategy(ABC):
    """What a ``label_strategy`` factory returns. ``features`` names the pathway whose mean-pooled features
    ``select`` reads (``pool.features``); None: the strategy needs no model and no checkpoint."""

    features: Pathway | None = None

    @abstractmethod
    def select(self, pool: WindowPool, budget: int, seed: int, progress: SelectionProgress) -> Sequence[str]:
        """``budget`` distinct ids of ``pool`` (``1 <= budget <= len(pool.ids)``), a function of the seed."""


def budget_count(budget: str, pool_size: int) -> tuple[int, float | None]:
    """``--budget`` as a count of windows and the percentage it was given as (``'1%'`` -> ``ceil(n / 100)``, at
    least 1, as the recipe's fraction mode counts; ``'15'`` -> 15, None)."""
    text = budget.strip()
    try:
        value = float(text.removesuffix("%")) if text.endswith("%") else int(text)
    except ValueError:
        raise LabelSelectionError(f"--budget {budget!r}: expected a percentage ('1%') or a count ('15')") from None
    percentage = value if text.endswith("%") else None
    if percentage is not None and not 0 < percentage <= 100:  # NaN too
        raise LabelSelectionError(f"--budget {budget!r}: a percentage must be in (0, 100]")
    count = label_count(pool_size, percentage) if percentage is not None else int(value)
    if count < 1:
        raise LabelSelectionError(f"--budget {budget!r}: label at least one window")
    if count > pool_size:
        raise LabelSelectionError(
            f"--budget {budget!r}: {count} windows is more than the {pool_size} training windows there are to choose "
            "from: lower it"
        )
    return count, percentage


def checked_selection(kind: str, pool: WindowPool, chosen: Sequence[str], budget: int) -> tuple[str, ...]:
    """The ids a strategy chose, sorted, once they are ``budget`` distinct ids of the pool (else an error naming
    the strategy: a bug in the plugin, not in the user's input)."""
    known = set(pool.ids)
    strangers = [sample_id for sample_id in chosen if sample_id not in known]
    if strangers or len(set(chosen)) != budget:
        raise LabelSelectionError(
            f"label strategy '{kind}' returned {len(set(chosen))} distinct ids ({len(strangers)} not in the pool, e.g. "
            f"{strangers[:3]}) for a budget of {budget}: the plugin is wrong"
        )
    return tuple(sorted(chosen))
