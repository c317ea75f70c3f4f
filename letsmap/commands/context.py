"""Per-process CLI state shared by every command group: the loaded plugins, honouring --no-plugins."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from letsmap.plugin_manager import LoadedPlugins, load_plugins
from letsmap.recipe import LoadedRecipe, RecipeError, load_recipe

_state: dict[str, Any] = {"autoload": None}


def set_autoload(enabled: bool | None) -> None:
    """``False`` for --no-plugins; ``None`` lets the environment decide."""
    if _state["autoload"] != enabled:
        _state["autoload"] = enabled
        _state.pop("loaded", None)  # loaded under the other setting


def plugins_loaded() -> LoadedPlugins:
    """Load plugins once per process."""
    if "loaded" not in _state:
        _state["loaded"] = load_plugins(autoload=_state["autoload"])
    return _state["loaded"]


def load_or_exit(path: Path, overrides: list[str]) -> LoadedRecipe:
    """Load a recipe with the loaded plugins; on error print every problem and exit 1 before anything is written."""
    try:
        return load_recipe(path, plugins_loaded().registry, overrides)
    except RecipeError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
