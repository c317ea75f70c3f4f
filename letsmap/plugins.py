"""The plugin manager: loads built-in and third-party plugins from the ``letsmap`` entry points.

Built-ins (in ``plugins/``) are entry points of the ``letsmap`` distribution itself, exactly like a
third-party package's. A plugin that fails to import warns once, naming its distribution and the
error, and is skipped. Third-party autoloading is off when ``LETSMAP_DISABLE_PLUGIN_AUTOLOAD`` is
set to a non-empty value other than ``0`` (or with the CLI flag ``--no-plugins``). A hook that raises or
returns a malformed spec is skipped the same way; two providers of one kind are an error naming both.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from types import ModuleType

import pluggy

from letsmap import hookspecs
from letsmap.registry import Registry, RegistryBuilder, check_spec
from letsmap.slots import SLOT_HOOKS

ENTRY_POINT_GROUP = "letsmap"
BUILTIN_DISTRIBUTION = "letsmap"
DISABLE_AUTOLOAD_ENV = "LETSMAP_DISABLE_PLUGIN_AUTOLOAD"


class PluginLoadWarning(UserWarning):
    """A plugin could not be imported or registered and was skipped."""


@dataclass(frozen=True)
class LoadedPlugins:
    """The outcome of loading: the pluggy manager (for lifecycle hooks) and the frozen registry."""

    manager: pluggy.PluginManager
    registry: Registry
    skipped: tuple[str, ...]  # "distribution:entry-point-name: error" for each skipped plugin


def autoload_disabled() -> bool:
    """Whether the environment turns third-party autoloading off."""
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "") not in ("", "0")


def _distribution(ep: EntryPoint) -> str:
    return ep.dist.name if ep.dist is not None else "<unknown distribution>"


def load_plugins(autoload: bool | None = None, extra_modules: Iterable[ModuleType | object] = ()) -> LoadedPlugins:
    """Load every plugin and freeze the registry.

    ``autoload=False`` skips third-party entry points (built-ins still load); ``None`` asks the
    environment. ``extra_modules`` are registered too (tests use this to add a plugin in-process).
    """
    if autoload is None:
        autoload = not autoload_disabled()
    manager = pluggy.PluginManager(hookspecs.PROJECT)
    manager.add_hookspecs(hookspecs)
    skipped: list[str] = []
    sources: list[tuple[object, str]] = []
    seen: set[tuple[str, str]] = set()
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = _distribution(ep)
        if (dist, ep.name) in seen:  # the same distribution can be visible twice on sys.path
            continue
        seen.add((dist, ep.name))
        if dist != BUILTIN_DISTRIBUTION and not autoload:
            continue
        try:
            module = ep.load()
            manager.register(module, name=f"{dist}:{ep.name}")
        except Exception as error:  # a broken plugin must not take the program down
            _skip(skipped, f"{dist}:{ep.name}", f"failed to load ({type(error).__name__}: {error})")
            continue
        sources.append((module, dist))
    for module in extra_modules:
        manager.register(module)
        sources.append((module, getattr(module, "__name__", repr(module))))
    return LoadedPlugins(manager=manager, registry=_collect(manager, sources, skipped), skipped=tuple(skipped))


def _collect(manager: pluggy.PluginManager, sources: list[tuple[object, str]], skipped: list[str]) -> Registry:
    """Ask each plugin for its specs slot by slot, so every spec is attributed to its provider."""
    builder = RegistryBuilder()
    for module, provider in sources:
        name = manager.get_name(module) or provider
        for slot, hook_name in SLOT_HOOKS.items():
            impl = getattr(module, hook_name, None)
            if impl is None:
                continue
            try:
                specs = list(impl() or [])
                for spec in specs:
                    check_spec(slot, spec, provider)
            except Exception as error:  # a raising hook or a malformed spec: skip this hook's specs, keep going
                _skip(skipped, name, f"hook {hook_name}: {type(error).__name__}: {error}")
                continue
            for spec in specs:
                builder.add(slot, spec, provider)  # two providers of one kind stay an error naming both
    return builder.freeze()


def _skip(skipped: list[str], name: str, why: str) -> None:
    message = f"letsmap plugin '{name}' skipped: {why}"
    warnings.warn(message, PluginLoadWarning, stacklevel=3)
    skipped.append(message)
