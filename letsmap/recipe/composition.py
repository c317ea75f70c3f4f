"""``extends``: a recipe over the one it extends. Tables merge key by key, except a table whose ``kind``
changes, which replaces the inherited one; ``stages`` merge by name; other lists replace; the child's
``unset`` paths are removed from what it extends first."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from letsmap.recipe.files import RecipeError, read_recipe_file
from letsmap.recipe.overrides import list_index


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Tables merge key by key, except one whose ``kind`` changes: it replaces the inherited table, whose
    fields belong to another kind. Anything else (lists included) is replaced by the override."""
    merged = dict(base)
    for key, value in override.items():
        inherited = merged.get(key)
        if isinstance(value, Mapping) and isinstance(inherited, Mapping) and _same_kind(inherited, value):
            merged[key] = deep_merge(inherited, value)
        else:
            merged[key] = value
    return merged


def _same_kind(inherited: Mapping[str, Any], override: Mapping[str, Any]) -> bool:
    return override.get("kind", inherited.get("kind")) == inherited.get("kind")


def _stage_names(stages: Any) -> list[str] | None:
    """The names of a stage list whose every entry is a table with a string name (else None)."""
    named = isinstance(stages, list) and all(isinstance(s, Mapping) and isinstance(s.get("name"), str) for s in stages)
    if not named:
        return None
    return [s["name"] for s in stages]


def merge_stages(inherited: Any, stages: Any, path: Path) -> Any:
    """A child's stages over the inherited ones, by name: a stage of an inherited name merges into it (as tables
    do) and keeps its place; a new stage goes after the inherited stage the child names before it (before the
    first one it names, when it comes first; at the end, when the child names none). Inherited stages the child
    does not name stay (``unset`` removes them). Lists without names replace, as lists do."""
    names, inherited_names = _stage_names(stages), _stage_names(inherited)
    if names is None or inherited_names is None:
        return stages
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise RecipeError(path, [f"stages: the name {repeated[0]!r} is given to more than one stage"])
    merged = list(inherited)
    named = [n for n in names if n in inherited_names]
    position = inherited_names.index(named[0]) if named else len(merged)
    for stage in stages:
        current = [s["name"] for s in merged]
        if stage["name"] in current:
            index = current.index(stage["name"])
            merged[index] = deep_merge(merged[index], stage)
            position = index + 1
        else:
            merged.insert(position, stage)
            position += 1
    return merged


def remove_inherited(data: dict[str, Any], dotted: str, path: Path) -> None:
    """Delete one ``unset`` path (``a.b.c``; a stage by its name or index: ``stages.finetune.init_from``)."""
    parts = dotted.split(".")
    node: Any = data
    for i, part in enumerate(parts):
        where = ".".join(parts[: i + 1])
        if isinstance(node, list):
            index = list_index(node, part)
            if index is None:
                raise RecipeError(path, [f"unset: {where!r} names no stage or index of what the recipe extends"])
            if i == len(parts) - 1:
                del node[index]
                return
            node = node[index]
        elif isinstance(node, dict) and part in node:
            if i == len(parts) - 1:
                del node[part]
                return
            node = node[part]
        else:
            raise RecipeError(path, [f"unset: {where!r} is not in the recipe it extends: nothing to remove"])


def load_raw(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The recipe dict with its ``extends`` chain resolved relative to each file: the child's ``unset`` paths
    are removed from the base first, then the child merges over it (``deep_merge``, stages by name)."""
    path = path.resolve()
    if path in _chain:
        raise RecipeError(path, [f"circular extends: {' -> '.join(str(p) for p in (*_chain, path))}"])
    data = read_recipe_file(path)
    base = data.pop("extends", None)
    unset = data.pop("unset", [])
    if base is None:
        if unset:
            raise RecipeError(path, ["unset: removes keys of the recipe it extends, and this one extends none"])
        return data
    if not isinstance(base, str):
        raise RecipeError(path, ["extends: must be one path (a string) to a base recipe"])
    if not isinstance(unset, list) or not all(isinstance(u, str) and u for u in unset):
        raise RecipeError(path, ["unset: must be a list of dotted key paths, e.g. [\"stages.finetune.init_from\"]"])
    base_path = (path.parent / base).resolve()
    if not base_path.is_file():
        raise RecipeError(path, [f"extends: base recipe not found: {base_path}"])
    inherited = load_raw(base_path, (*_chain, path))
    for dotted in unset:
        remove_inherited(inherited, dotted, path)
    stages = data.pop("stages", None)
    merged = deep_merge(inherited, data)
    if stages is not None:
        merged["stages"] = merge_stages(inherited.get("stages"), stages, path)
    return merged
