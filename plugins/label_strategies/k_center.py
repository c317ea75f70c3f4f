"""``k_center``: greedy k-center (the coreset of Sener & Savarese, ICLR 2018) on a pretrained pathway's features.

Each window is one vector, its camera-0 image's adapter features mean-pooled over the image (the semantic
pathway by default). The first centre is a window drawn from the seed; each next one is the window farthest
from every centre chosen so far, so the labelled set covers the feature space instead of its dense middle:
the greedy choice is within twice the best possible covering radius.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from letsmap.api import LabelStrategy, Pathway, PluginSpec, SelectionProgress, WindowPool, hookimpl, spec


class KCenterConfig(BaseModel):
    """Which pathway's features span the space, and whether each vector is scaled to unit length first."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["k_center"] = "k_center"
    pathway: Pathway = Field("semantic", description="the pathway whose mean-pooled adapter features are read")
    normalise: bool = Field(True, description="scale every feature vector to unit length (cosine geometry)")


def k_center_greedy(points: torch.Tensor, budget: int, first: int, progress: SelectionProgress) -> list[int]:
    """Indices of ``budget`` centres among ``points [N, F]``: ``first``, then each time the point farthest from
    the centres so far (ties: the lowest index; a chosen point is never chosen again)."""
    chosen = [first]
    distance = torch.linalg.vector_norm(points - points[first], dim=1)  # [N] to the nearest centre
    distance[first] = -1.0
    progress(1, budget)
    while len(chosen) < budget:
        centre = int(torch.argmax(distance))
        chosen.append(centre)
        distance = torch.minimum(distance, torch.linalg.vector_norm(points - points[centre], dim=1))
        distance[chosen] = -1.0
        progress(len(chosen), budget)
    return chosen


class KCenterStrategy(LabelStrategy):
    """Greedy k-center on the pooled features of ``config.pathway``."""

    def __init__(self, config: KCenterConfig) -> None:
        self.config = config
        self.features = config.pathway

    def select(self, pool: WindowPool, budget: int, seed: int, progress: SelectionProgress) -> Sequence[str]:
        if pool.features is None:
            raise ValueError("k_center: the pool has no features (the command encodes the windows for it)")
        points = pool.features.double()  # [N, F]
        if self.config.normalise:
            points = torch.nn.functional.normalize(points, dim=1)
        first = int(np.random.default_rng(seed).integers(len(pool.ids)))
        ids = pool.ids
        return [ids[i] for i in k_center_greedy(points, budget, first, progress)]


def build_k_center(config: KCenterConfig) -> KCenterStrategy:
    return KCenterStrategy(config)


@hookimpl
def letsmap_label_strategies() -> list[PluginSpec]:
    return [spec(KCenterConfig, build_k_center, "greedy k-center on a pretrained pathway's pooled features")]
