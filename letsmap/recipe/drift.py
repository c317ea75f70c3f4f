"""What differs between the recipe a finished run was made with and the one that would make it now.

A sweep or a study reuses a finished run only while its recipe resolves as it did: a base recipe it
extends may have changed since (the quickstart's defaults, say), and override strings alone cannot see
that. The run's ``recipe.json`` is read through the current schema first, so a field added since with a
default the run had is not a difference, while one whose value the run did not have is. A checkpoint a
stage starts from (``init_from``) that was written after the run started is a difference too: what the run
started from was rerun since, under the same path.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from letsmap.recipe.files import RecipeError
from letsmap.recipe.validation import load_recipe, recipe_values, validate_recipe
from letsmap.registry import Registry

MAX_LISTED = 6  # differences named in one message; the count says how many more


def _leaves(data: Any) -> dict[str, Any]:
    """Every leaf of a resolved recipe (a scalar or an empty table or list) by its dotted path (``stages.0.epochs``)."""
    values = recipe_values(data)
    return {where: value for where, value, _ in values if not (isinstance(value, Mapping | list) and value)}


def recipe_differences(stored: Mapping[str, Any], resolved: Mapping[str, Any], registry: Registry,
                       source: Path | str = "recipe.json") -> list[str]:
    """``"path: A (the run), B (now)"`` for each leaf where a run's stored recipe and ``resolved`` (a recipe's
    ``model_dump(mode="json")``) differ, the stored one read through the current schema; empty when the same
    recipe. A stored recipe the schema no longer takes is one difference naming why."""
    try:
        current = validate_recipe(dict(stored), registry, source).model_dump(mode="json")
    except RecipeError as error:
        return [f"{source} no longer validates: {'; '.join(error.problems)}"]
    before, now = _leaves(current), _leaves(dict(resolved))
    missing = object()
    shown = lambda values, path: repr(values[path]) if path in values else "(absent)"  # noqa: E731
    return [f"{path}: {shown(before, path)} (the run), {shown(now, path)} (now)"
            for path in sorted({*before, *now}) if before.get(path, missing) != now.get(path, missing)]


def rewritten_starts(resolved: Mapping[str, Any], started: float, root: Path = Path()) -> list[str]:
    """The checkpoint files a resolved recipe's stages start from (``init_from``, relative to ``root``: the working
    directory the run had) that were written after ``started`` (seconds since the epoch: when the run began)."""
    starts = [(i, s["init_from"]) for i, s in enumerate(resolved.get("stages", [])) if s.get("init_from")]
    return [f"stages.{i}.init_from: {path} was written after this run started (what it starts from was run again)"
            for i, path in starts if (root / path).is_file() and (root / path).stat().st_mtime > started]


def run_differences(recipe: Path, overrides: Sequence[str], stored: Path, registry: Registry,
                    root: Path = Path()) -> list[str]:
    """How a finished run, whose resolved recipe is ``stored`` (its ``recipe.json``), differs from what ``recipe``
    with ``overrides`` would run now: ``recipe_differences``, then ``rewritten_starts`` since ``stored`` was
    written (when the run began); empty when the run is current."""
    try:
        now = load_recipe(recipe, registry, overrides).recipe.model_dump(mode="json")
    except RecipeError as error:
        return [f"the recipe does not load now: {problem}" for problem in error.problems]
    try:
        kept = json.loads(stored.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as error:
        return [f"{stored}: unreadable ({error})"]
    if not isinstance(kept, dict):
        return [f"{stored}: not a recipe (a JSON {type(kept).__name__})"]
    return recipe_differences(kept, now, registry, stored) + rewritten_starts(now, stored.stat().st_mtime, root)


def describe_differences(differences: list[str]) -> str:
    """The first ``MAX_LISTED`` differences joined, with how many more there are."""
    shown = "; ".join(differences[:MAX_LISTED])
    more = len(differences) - MAX_LISTED
    return shown + (f"; and {more} more" if more > 0 else "")
