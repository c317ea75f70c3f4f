"""``random``: a seeded random set, the set the recipe's ``labels.mode = "fraction"`` draws.

With every training window labelled (the synthetic world), ``--budget P% --seed K`` gives the very set of
``labels = { mode = "fraction", fraction = P / 100 }`` with ``labels.seed + labels.set_index = K``: the same
seeded order of the sorted pool, and the same count. Where some windows have no label the fraction mode draws
from the labelled ones only, and the sets differ.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from pydantic import BaseModel, ConfigDict

from letsmap.api import LabelStrategy, PluginSpec, SelectionProgress, WindowPool, hookimpl, seeded_order, spec


class RandomConfig(BaseModel):
    """No options: the seed decides."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["random"] = "random"


class RandomStrategy(LabelStrategy):
    """The first ``budget`` ids of the seed's order of the pool; a larger budget takes a superset (nested)."""

    def select(self, pool: WindowPool, budget: int, seed: int, progress: SelectionProgress) -> Sequence[str]:
        chosen = seeded_order(list(pool.ids), seed)[:budget]
        progress(budget, budget)
        return chosen


def build_random(config: RandomConfig) -> RandomStrategy:
    return RandomStrategy()


@hookimpl
def letsmap_label_strategies() -> list[PluginSpec]:
    return [spec(RandomConfig, build_random, "a seeded random set (the recipe's fraction mode)")]
