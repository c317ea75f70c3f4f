"""``spread``: windows evenly spaced in time within each sequence, so every street is labelled and neighbouring
frames, nearly the same image, are not labelled twice.

The budget is shared out in proportion to the sequences' lengths (largest remainder; equal remainders in the
seed's order of the sequences); in a sequence of n windows that gets k, window ``floor((i + phase) * n / k)`` is
taken for i < k, with one phase in [0, 1) per sequence drawn from the seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from letsmap.api import LabelStrategy, PluginSpec, SelectionProgress, WindowPool, hookimpl, spec


class SpreadConfig(BaseModel):
    """No options: the seed picks the phase of every sequence and breaks ties in the budget's share."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["spread"] = "spread"


def share_budget(lengths: Sequence[int], budget: int, rng: np.random.Generator) -> list[int]:
    """How many windows each sequence gets: proportional to ``lengths``, summing to ``budget <= sum(lengths)``."""
    exact = np.asarray(lengths, dtype=np.float64) * budget / sum(lengths)
    counts = np.floor(exact).astype(int)
    tie_order = rng.permutation(len(lengths))  # equal remainders: the seed decides
    by_remainder = sorted(range(len(lengths)), key=lambda s: (-(exact[s] - counts[s]), tie_order[s]))
    for sequence in by_remainder[: budget - int(counts.sum())]:
        counts[sequence] += 1  # a remainder > 0 means floor < exact <= length: room for one more
    return counts.tolist()


class SpreadStrategy(LabelStrategy):
    """Evenly spaced windows per sequence, the budget shared by sequence length."""

    def select(self, pool: WindowPool, budget: int, seed: int, progress: SelectionProgress) -> Sequence[str]:
        rng = np.random.default_rng(seed)
        sequences = list(pool.sequences.values())
        counts = share_budget([len(ids) for ids in sequences], budget, rng)
        chosen = []
        for ids, count in zip(sequences, counts, strict=True):
            phase = rng.random()
            chosen += [ids[int((i + phase) * len(ids) / count)] for i in range(count)]
        progress(budget, budget)
        return chosen


def build_spread(config: SpreadConfig) -> SpreadStrategy:
    return SpreadStrategy()


@hookimpl
def letsmap_label_strategies() -> list[PluginSpec]:
    return [spec(SpreadConfig, build_spread, "evenly spaced in time within each sequence")]
