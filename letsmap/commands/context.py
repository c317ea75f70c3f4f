"""Per-process CLI state shared by every command group: the loaded plugins, honouring --no-plugins and --disable."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from letsmap.plugin_manager import LoadedPlugins, load_plugins
from letsmap.recipe import LoadedRecipe, RecipeError, load_recipe

_state: dict[str, Any] = {"autoload": None, "disabled": ()}

SetOption = Annotated[list[str], typer.Option("--set", help="Override: dotted.path=value (TOML value).")]


def set_autoload(enabled: bool | None, disabled: tuple[str, ...] = ()) -> None:
    """``False`` for --no-plugins (``None`` lets the environment decide); ``disabled``: the --disable names."""
    if (_state["autoload"], _state["disabled"]) != (enabled, disabled):
        _state["autoload"], _state["disabled"] = enabled, disabled
        _state.pop("loaded", None)  # loaded under other settings


def plugin_arguments() -> list[str]:
    """The root options that load the plugins as this process did, for the processes it starts."""
    disabled = [f"--disable={name}" for name in _state["disabled"]]
    return ["--no-plugins"] * (_state["autoload"] is False) + disabled


def plugins_loaded() -> LoadedPlugins:
    """Load plugins once per process."""
    if "loaded" not in _state:
        _state["loaded"] = load_plugins(autoload=_state["autoload"], disabled=_state["disabled"])
    return _state["loaded"]


def load_or_exit(path: Path, overrides: list[str]) -> LoadedRecipe:
    """Load a recipe with the loaded plugins; on error print every problem and exit 1 before anything is written."""
    try:
        return load_recipe(path, plugins_loaded().registry, overrides)
    except RecipeError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
