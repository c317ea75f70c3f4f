"""Per-process CLI state shared by every command group: the loaded plugins, honouring --no-plugins."""

from __future__ import annotations

from typing import Any

from letsmap.plugins import LoadedPlugins, load_plugins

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
