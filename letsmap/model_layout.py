"""Which parts a LetsMap model may have together, checked once for recipes and for models built in code.

A model needs a pathway; the semantic pathway, the heads and a voxel grid read lifted voxels, so they need
a lifting, and a lifting fills a voxel grid. The recipe validator and ``LetsMapModel`` both ask
``layout_problem``, so a recipe and a model assembled in code are refused with the same message.
"""

from __future__ import annotations

from collections.abc import Iterable


def layout_problem(*, geometric: bool, semantic: bool, lifting: bool, grid: bool, heads: Iterable[str]) -> str | None:
    """What the parts cannot do together, in recipe paths; None when nothing."""
    if not (geometric or semantic):
        return "model: at least one of model.geometric and model.semantic is needed"
    if not lifting:
        needs = [f"model.heads.{name}" for name in heads] + ["model.semantic"] * semantic + ["model.voxel_grid"] * grid
        if needs:
            return (
                f"model.lifting is not set, but {', '.join(needs)} need it (they read lifted voxels): set "
                'model.lifting (e.g. { kind = "uniform" }), or remove them for a geometry-only model'
            )
    elif not grid:
        return "model.lifting is set but model.voxel_grid is not: the lifting fills its voxels"
    return None
