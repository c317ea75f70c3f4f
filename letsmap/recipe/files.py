"""Reading one recipe file (TOML or JSON) into a dict, and the error that names a recipe file's problems."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from letsmap.errors import LetsMapError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

RECIPE_SUFFIXES = (".toml", ".json")


class RecipeError(LetsMapError):
    """One or more problems with one recipe file, each naming the file and the field path."""

    def __init__(self, path: Path | str, problems: Sequence[str]) -> None:
        self.path, self.problems = Path(path), list(problems)
        super().__init__("\n".join(f"{self.path}: {p}" for p in self.problems))


def read_recipe_file(path: Path) -> dict[str, Any]:
    """Parse one TOML or JSON file into a dict (no ``extends`` resolution)."""
    if not path.is_file():
        raise RecipeError(path, ["file not found"])
    if path.suffix not in RECIPE_SUFFIXES:
        raise RecipeError(path, [f"unsupported recipe format '{path.suffix}': use one of {RECIPE_SUFFIXES}"])
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise RecipeError(path, [f"not UTF-8 text (byte {error.start}): save the recipe as UTF-8"]) from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as error:
        raise RecipeError(path, [f"cannot parse: {error}"]) from error
    except RecursionError:
        raise RecipeError(path, ["nested too deeply to parse: a recipe is a few levels of tables"]) from None
    if not isinstance(data, dict):
        raise RecipeError(path, ["a recipe must be a table/object at the top level"])
    return data
