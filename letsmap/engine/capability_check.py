"""Cross-slot checks of a recipe: what each chosen kind requires against what its neighbours provide.

Every kind's ``requires`` (``letsmap.capabilities``) is matched against the recipe and the
``provides`` of the kinds in the other slots; a problem names both recipe paths, e.g.
``stages.0.pretext.1 ('tmae') masks images, so model.semantic.adapter must provide masking: 'bifpn'
does not (kinds that do: masked_conv)``. A head that declares no role is not checked for one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

from letsmap.capabilities import Provides, Requires
from letsmap.registry import Registry
from letsmap.slots import Slot

TRUTH_NAMES = {
    "bev": "BEV label", "depth": "ground-truth depth", "fv_window": "front-view class map of every window frame",
}  # the built-in truths; others by their name


class Chosen(NamedTuple):
    """One kind a recipe chooses: where, in which slot, its config, and the stage it is part of (if any)."""

    path: str
    slot: Slot
    config: Any
    stage: int | None = None


def chosen_kinds(recipe: Any) -> Iterator[Chosen]:
    """Every kind the recipe chooses, in recipe order."""
    model = recipe.model
    yield Chosen("data", "dataset", recipe.data)
    yield Chosen("model.backbone", "backbone", model.backbone)
    if model.geometric is not None:
        yield Chosen("model.geometric.adapter", "adapter", model.geometric.adapter)
        yield Chosen("model.geometric.field", "field", model.geometric.field)
    if model.semantic is not None:
        yield Chosen("model.semantic.adapter", "adapter", model.semantic.adapter)
    if model.lifting is not None:
        yield Chosen("model.lifting", "lifting", model.lifting)
    for name, head in model.heads.items():
        yield Chosen(f"model.heads.{name}", "head", head)
    for index, stage in enumerate(recipe.stages):
        for position, pretext in enumerate(stage.pretext):
            yield Chosen(f"stages.{index}.pretext.{position}", "pretext", pretext, index)
    for index, logger in enumerate(recipe.runtime.loggers):
        yield Chosen(f"runtime.loggers.{index}", "logger", logger)


def capability_problems(recipe: Any, registry: Registry) -> list[str]:
    """Every requirement of a chosen kind that the recipe's other slots do not meet."""
    problems = []
    for chosen in chosen_kinds(recipe):
        needs = registry.spec(chosen.slot, chosen.config.kind).requirements(chosen.config)
        where = f"{chosen.path} ('{chosen.config.kind}')"
        problems += _pathway_problems(where, needs, recipe.model)
        problems += _head_problems(where, needs, recipe.model, registry)
        problems += _masking_problems(where, needs, recipe.model, registry)
        problems += _truth_problems(where, needs, recipe.data, registry)
        mode = recipe.stages[chosen.stage].mode if chosen.stage is not None else None
        if needs.stage is not None and mode is not None and needs.stage != mode:
            problems.append(f"{where} runs in {needs.stage} stages, but stages.{chosen.stage}.mode is '{mode}'")
    model = recipe.model
    if model.bev_head in model.heads:  # the head predict_bev reads must compute BEV maps
        problems += _head_problems("model.bev_head", Requires(heads={model.bev_head: "bev"}), model, registry)
    return problems


def _pathway_problems(where: str, needs: Requires, model: Any) -> list[str]:
    pathways = dict.fromkeys((*needs.pathways, *(("semantic",) if needs.masking else ())))
    return [f"{where} requires model.{p}, which the recipe does not set" for p in pathways if getattr(model, p) is None]


def _head_problems(where: str, needs: Requires, model: Any, registry: Registry) -> list[str]:
    problems = []
    defined = ", ".join(model.heads) or "none"
    for name, role in needs.heads.items():
        head = model.heads.get(name)
        if head is None:
            problems.append(f"{where} reads model.heads.{name} (a '{role}' head), but model.heads has: {defined}")
            continue
        provided = registry.spec("head", head.kind).provides.head_role
        if provided is not None and provided != role:
            doing = _kinds_providing(registry, "head", lambda p, role=role: p.head_role == role)
            problems.append(
                f"{where} reads model.heads.{name} as a '{role}' head, but model.heads.{name} ('{head.kind}') is a "
                f"'{provided}' head (head kinds with role '{role}': {doing})"
            )
    return problems


def _masking_problems(where: str, needs: Requires, model: Any, registry: Registry) -> list[str]:
    if not needs.masking:
        return []
    problems = []
    adapter = model.semantic.adapter if model.semantic is not None else None
    if adapter is not None and not registry.spec("adapter", adapter.kind).provides.masking:
        doing = _kinds_providing(registry, "adapter", lambda p: p.masking)
        problems.append(
            f"{where} masks images, so model.semantic.adapter must provide masking: '{adapter.kind}' does not "
            f"(kinds that do: {doing})"
        )
    lifting = model.lifting
    if lifting is None or not registry.spec("lifting", lifting.kind).provides.visibility:
        doing = _kinds_providing(registry, "lifting", lambda p: p.visibility)
        chosen = "is not set" if lifting is None else f"'{lifting.kind}' does not"
        problems.append(
            f"{where} masks images, so model.lifting must provide voxel visibility: {chosen} (kinds that do: {doing})"
        )
    return problems


def _truth_problems(where: str, needs: Requires, data: Any, registry: Registry) -> list[str]:
    provided = registry.spec("dataset", data.kind).provides.truth
    problems = []
    for truth in needs.truth:
        if truth not in provided:
            doing = _kinds_providing(registry, "dataset", lambda p, truth=truth: truth in p.truth)
            problems.append(
                f"{where} needs {TRUTH_NAMES.get(truth, truth)}s, but data ('{data.kind}') does not provide them "
                f"(dataset kinds that do: {doing})"
            )
    return problems


def _kinds_providing(registry: Registry, slot: Slot, offers: Callable[[Provides], bool]) -> str:
    return ", ".join(kind for kind in registry.kinds(slot) if offers(registry.spec(slot, kind).provides)) or "none"
