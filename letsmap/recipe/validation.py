"""Validating a recipe dict strictly into the recipe model, with one readable report of every problem."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from letsmap.recipe.composition import load_raw
from letsmap.recipe.files import RecipeError
from letsmap.recipe.overrides import apply_overrides
from letsmap.recipe.schema import recipe_model
from letsmap.registry import Registry, nearest_kind
from letsmap.slots import Slot


def _field_path(loc: Sequence[Any]) -> str:
    """A pydantic loc as a dotted path (``_without_union_tags`` drops the tags pydantic inserts)."""
    return ".".join(str(p) for p in loc)


def _slot_of(loc: Sequence[Any]) -> Slot | None:
    names = [p for p in loc if isinstance(p, str)]
    if names[:1] == ["data"]:
        return "dataset"
    if names[:2] == ["model", "backbone"]:
        return "backbone"
    if names[:2] == ["model", "lifting"]:
        return "lifting"
    if names[:2] == ["model", "heads"]:
        return "head"
    if names[:1] == ["stages"] and "pretext" in names:
        return "pretext"
    if names[:2] == ["runtime", "loggers"]:
        return "logger"
    if names[:2] in (["model", "geometric"], ["model", "semantic"]) and len(names) > 2:
        return "field" if names[2] == "field" else "adapter"
    return None


def describe_errors(error: ValidationError, registry: Registry, data: Mapping[str, Any]) -> list[str]:
    """Turn pydantic errors into lines naming the field path and, for kinds, the valid kinds."""
    problems = []
    for item in error.errors(include_url=False):
        loc = list(item["loc"])
        kind_error = item["type"] in ("union_tag_invalid", "union_tag_not_found") or (
            loc and loc[-1] == "kind" and item["type"] == "literal_error"
        )
        slot = _slot_of(loc)
        if kind_error and slot is not None:
            if loc[-1] != "kind":
                loc.append("kind")
            valid = registry.kinds(slot)
            given = item.get("input")
            given = given.get("kind") if isinstance(given, Mapping) else given
            conflict = registry.conflict(slot, given) if isinstance(given, str) else None
            if conflict is not None:
                problems.append(f"{_field_path(loc)}: {conflict}")
                continue
            near = nearest_kind(str(given), valid) if given is not None else None
            hint = f"; did you mean '{near}'?" if near else ""
            problems.append(f"{_field_path(loc)}: unknown {slot} kind {given!r}; valid kinds: {', '.join(valid)}{hint}")
            continue
        problems.append(
            f"{_field_path(_without_union_tags(loc, data))}: {item['msg']} (got {_short(item.get('input'))})"
        )
    return problems


def _without_union_tags(loc: Sequence[Any], data: Any) -> list[Any]:
    """pydantic puts the union tag (the kind) after a discriminated field; walk the data to drop it."""
    clean, node = [], data
    for part in loc:
        if isinstance(node, Mapping) and part not in node and node.get("kind") == part:
            continue  # a tag, not a key
        if isinstance(node, str) and node == part:
            continue  # the tag of a kind given by name alone
        clean.append(part)
        if isinstance(node, Mapping):
            node = node.get(part)
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
        else:
            node = None
    return clean


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True)
class LoadedRecipe:
    """A validated recipe and where it came from."""

    path: Path
    recipe: BaseModel
    raw: dict[str, Any]


MAX_NESTING = 32  # a recipe is a few levels of tables; deeper is a damaged or crafted file


def recipe_values(data: Any) -> Iterator[tuple[str, Any, int]]:
    """Every value of a parsed recipe with its dotted path and nesting depth, in file order (no recursion, so a
    crafted depth cannot exhaust the stack)."""
    stack: list[tuple[str, Any, int]] = [("", data, 0)]
    while stack:
        where, value, depth = stack.pop()
        yield where, value, depth
        items = value.items() if isinstance(value, Mapping) else enumerate(value) if isinstance(value, list) else ()
        children = [(f"{where}.{key}".lstrip("."), child, depth + 1) for key, child in items]
        stack.extend(reversed(children))


def recipe_value_problems(data: Any) -> list[str]:
    """A nesting deeper than ``MAX_NESTING``, or the paths of every inf / nan (no setting means anything by them)."""
    problems = []
    for where, value, depth in recipe_values(data):
        if depth > MAX_NESTING:
            section = where.split(".")[0]
            return [f"{section}: nested more than {MAX_NESTING} levels deep; a recipe is a few levels of tables"]
        if isinstance(value, float) and not math.isfinite(value):
            problems.append(f"{where or '<recipe>'}: {value} is not a finite number")
    return problems


def validate_recipe(data: dict[str, Any], registry: Registry, path: Path | str = "<recipe>") -> BaseModel:
    """Validate a recipe dict strictly (as JSON: lists are tuples, ints are floats, nothing else converts);
    RecipeError lists every problem."""
    problems = recipe_value_problems(data)
    if problems:
        raise RecipeError(path, problems)
    text = json.dumps(data, default=str)  # TOML dates become strings, which no field takes
    try:
        return recipe_model(registry).model_validate_json(text, strict=True)
    except ValidationError as error:
        raise RecipeError(path, describe_errors(error, registry, data)) from None


def load_recipe(path: Path | str, registry: Registry, overrides: Sequence[str] = ()) -> LoadedRecipe:
    """Read, extend, override and validate one recipe file."""
    path = Path(path)
    raw = load_raw(path)
    try:
        raw = apply_overrides(raw, overrides)
    except ValueError as error:
        raise RecipeError(path, [str(error)]) from None
    return LoadedRecipe(path=path, recipe=validate_recipe(raw, registry, path), raw=raw)
