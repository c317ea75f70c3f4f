"""The plugin manager: loads built-in and third-party plugins from the ``letsmap`` entry points.

Built-ins (in ``plugins/``) are entry points of the ``letsmap`` distribution itself, exactly like a
third-party package's. A plugin that fails to import warns once, naming its distribution and the
error, and is skipped. Third-party autoloading is off when ``LETSMAP_DISABLE_PLUGIN_AUTOLOAD`` is
set to a non-empty value other than ``0`` (or with the CLI flag ``--no-plugins``). A hook that raises or
returns a malformed spec is skipped the same way. Plugin code that raises ``SystemExit`` or
``KeyboardInterrupt`` is skipped too (only a Ctrl-C the user pressed while loading goes through).
A kind two distributions provide, or one that shadows a built-in, warns and becomes an error only
for recipes using it; a ``@hookimpl`` whose name is no LetsMap hook (a misspelling) warns.
"""

from __future__ import annotations

import difflib
import os
import signal
import threading
import warnings
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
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
    skipped: tuple[str, ...]  # every warning of loading: skipped plugins, conflicting kinds, unknown hooks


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
    with _user_interrupt() as pressed:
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
            except BaseException as error:  # a broken plugin must not take the program down, nor exit it
                _reraise_user_interrupt(error, pressed)
                _skip(skipped, f"{dist}:{ep.name}", f"failed to load ({type(error).__name__}: {error})")
                continue
            sources.append((module, dist))
        for module in extra_modules:
            manager.register(module)
            sources.append((module, getattr(module, "__name__", repr(module))))
        registry = _collect(manager, sources, skipped, pressed)
    for conflict in registry.conflicts():
        _warn(skipped, f"letsmap plugins: {conflict}")
    _warn_unknown_hooks(manager, skipped)
    return LoadedPlugins(manager=manager, registry=registry, skipped=tuple(skipped))


@contextmanager
def _user_interrupt() -> Iterator[threading.Event]:
    """An event set when the user presses Ctrl-C (SIGINT) while plugins load; plugin code raising
    KeyboardInterrupt itself leaves it clear."""
    pressed = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield pressed
        return
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum: int, frame: object) -> None:
        pressed.set()
        if callable(previous):
            previous(signum, frame)
        elif previous != signal.SIG_IGN:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield pressed
    finally:
        signal.signal(signal.SIGINT, previous)


def _reraise_user_interrupt(error: BaseException, pressed: threading.Event) -> None:
    if isinstance(error, KeyboardInterrupt) and pressed.is_set():
        raise error


def _warn_unknown_hooks(manager: pluggy.PluginManager, skipped: list[str]) -> None:
    """pluggy's check_pending as warnings: a ``@hookimpl`` named after no hook spec is never called."""
    specs = [name for name in vars(hookspecs) if name.startswith(f"{hookspecs.PROJECT}_")]
    for name, caller in vars(manager.hook).items():
        if name.startswith("_") or caller.has_spec():
            continue
        for impl in caller.get_hookimpls():
            near = difflib.get_close_matches(name, specs, n=1)
            hint = f"; did you mean '{near[0]}'?" if near else ""
            why = f"hook '{name}' is not a LetsMap hook, so it is never called{hint}"
            _warn(skipped, f"letsmap plugin '{impl.plugin_name}': {why}")


def _collect(
    manager: pluggy.PluginManager, sources: list[tuple[object, str]], skipped: list[str], pressed: threading.Event
) -> Registry:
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
            except BaseException as error:  # a raising hook or a malformed spec: skip this hook's specs, keep going
                _reraise_user_interrupt(error, pressed)
                _skip(skipped, name, f"hook {hook_name}: {type(error).__name__}: {error}")
                continue
            for spec in specs:
                builder.add(slot, spec, provider)  # two providers of one kind become a conflict naming both
    return builder.freeze()


def _skip(skipped: list[str], name: str, why: str) -> None:
    _warn(skipped, f"letsmap plugin '{name}' skipped: {why}")


def _warn(skipped: list[str], message: str) -> None:
    warnings.warn(message, PluginLoadWarning, stacklevel=4)
    skipped.append(message)
