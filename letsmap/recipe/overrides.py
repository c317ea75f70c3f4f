"""``--set dotted.path=value`` overrides, applied to a recipe dict after its ``extends`` chain is merged."""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def list_index(items: list[Any], part: str) -> int | None:
    """``part`` as a position in ``items``: a digit, or the name of a table in it (a stage's name)."""
    if part.isdigit():
        return int(part) if int(part) < len(items) else None
    names = [item.get("name") if isinstance(item, Mapping) else None for item in items]
    return names.index(part) if part in names else None


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a", "b", "c"], value); the value is read as TOML, else as a string."""
    if "=" not in text:
        raise ValueError(f"--set '{text}': expected dotted.path=value")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ValueError(f"--set '{text}': empty segment in the dotted path")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return parts, value


def override_value(value: Any) -> str:
    """``value`` written so that ``parse_override`` reads it back: JSON for scalars and lists (JSON's numbers,
    strings, booleans and arrays are TOML's), a TOML inline table for a mapping (JSON's object is not TOML)."""
    if isinstance(value, Mapping):
        entries = ", ".join(f"{json.dumps(str(k))} = {override_value(v)}" for k, v in value.items())
        return "{ " + entries + " }" if entries else "{}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(override_value(v) for v in value) + "]"
    return json.dumps(value)


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``--set`` overrides; integer segments index into lists (``stages.0.epochs=3``), and a stage is also
    found by its name (``stages.finetune.epochs=3``)."""
    for text in overrides:
        parts, value = parse_override(text)
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                index = list_index(node, part)
                if index is None:
                    raise ValueError(f"--set '{text}': '{part}' is no index or stage name of a list of {len(node)}")
                if last:
                    node[index] = value
                else:
                    node = node[index]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
            else:
                raise ValueError(f"--set '{text}': '{'.'.join(parts[:i])}' is not a table")
    return data
