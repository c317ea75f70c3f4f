"""The plugin manager: pluggy loads the plugins of the ``letsmap`` entry points and their specs fill the registry.

Built-ins (``letsmap.builtins``) are entry points of the ``letsmap`` distribution itself, exactly like a
third-party package's; each plugin is registered under ``<distribution>:<entry point>``. A plugin that
fails to import warns once, naming that plugin and the error, and is skipped; so is a plugin whose
``@hookimpl`` names no LetsMap hook (a misspelling, found by pluggy's ``check_pending``) and a hook that
raises or returns a malformed spec (only that hook's specs). Plugin code that raises ``SystemExit`` or
``KeyboardInterrupt`` is skipped too (only a Ctrl-C the user pressed while loading goes through).
Third-party autoloading is off when ``LETSMAP_DISABLE_PLUGIN_AUTOLOAD`` is set to a non-empty value
other than ``0`` (or with ``letsmap --no-plugins``); ``disabled`` names (``letsmap --disable NAME``:
an entry-point name or a distribution) are blocked in pluggy and never imported. A kind two
distributions provide, or one that shadows a built-in, warns and becomes an error only for recipes using it.

While a command runs (the lifecycle hooks of a run, a logger's methods) plugin code goes through
``plugin_code``: whatever it raises, ``SystemExit`` and its own ``KeyboardInterrupt`` included, becomes one
``PluginRunError`` naming the plugin, and the command stops with exit 1 (never 0 without its work done).
"""

from __future__ import annotations

import difflib
import os
import signal
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from importlib.metadata import EntryPoint, entry_points
from types import ModuleType
from typing import Any

import pluggy

from letsmap import hookspecs
from letsmap.errors import LetsMapError
from letsmap.registry import Registry, RegistryBuilder, check_spec
from letsmap.slots import SLOT_HOOKS

ENTRY_POINT_GROUP = "letsmap"
BUILTIN_DISTRIBUTION = "letsmap"
DISABLE_AUTOLOAD_ENV = "LETSMAP_DISABLE_PLUGIN_AUTOLOAD"


class PluginLoadWarning(UserWarning):
    """A plugin could not be imported or registered and was skipped."""


class PluginRunError(LetsMapError):
    """A plugin's code failed (raised, exited or interrupted itself) while a command ran it."""


@dataclass(frozen=True)
class LoadedPlugins:
    """The outcome of loading: the pluggy manager (for lifecycle hooks) and the frozen registry."""

    manager: pluggy.PluginManager
    registry: Registry
    skipped: tuple[str, ...]  # every warning of loading: skipped plugins, conflicting kinds, unknown hooks
    providers: dict[str, str]  # plugin name in the manager -> the distribution (or module) that provides it

    def call_hook(self, hook_name: str, **kwargs: Any) -> None:
        """A lifecycle hook, one plugin at a time inside ``plugin_code``: the first that fails stops the
        command with a ``PluginRunError`` naming it."""
        for name, call in hook_calls(self.manager, hook_name, **kwargs):
            remedy = f"fix or remove the plugin, or leave it out with letsmap --disable {name}"
            with plugin_code(name, f"hook {hook_name}", remedy):
                call()


def autoload_disabled() -> bool:
    """Whether the environment turns third-party autoloading off."""
    return os.environ.get(DISABLE_AUTOLOAD_ENV, "") not in ("", "0")


def _distribution(ep: EntryPoint) -> str:
    return ep.dist.name if ep.dist is not None else "<unknown distribution>"


def load_plugins(
    autoload: bool | None = None,
    extra_modules: Iterable[ModuleType | object] = (),
    disabled: Iterable[str] = (),
) -> LoadedPlugins:
    """Load every plugin and freeze the registry.

    ``autoload=False`` skips third-party entry points (built-ins still load); ``None`` asks the
    environment. ``extra_modules`` are registered too (tests use this to add a plugin in-process).
    ``disabled``: entry-point names or distributions not to load at all.
    """
    if autoload is None:
        autoload = not autoload_disabled()
    manager = pluggy.PluginManager(hookspecs.PROJECT)
    manager.add_hookspecs(hookspecs)
    disabled = list(disabled)
    for name in disabled:
        manager.set_blocked(name)
    skipped: list[str] = []
    providers: dict[str, str] = {}
    with _user_interrupt() as pressed:
        known = _load_entry_points(manager, autoload, providers, skipped, pressed)
        for module in extra_modules:
            name = manager.register(module)
            if name is not None:
                providers[name] = name
            known.add(manager.get_canonical_name(module))
        _skip_unknown_hooks(manager, skipped)
        registry = _collect(manager, providers, skipped, pressed)
    for name in disabled:
        if name not in known:
            _warn(skipped, f"letsmap --disable '{name}': no plugin has that entry-point name or distribution")
    for conflict in registry.conflicts():
        _warn(skipped, f"letsmap plugins: {conflict}")
    return LoadedPlugins(manager=manager, registry=registry, skipped=tuple(skipped), providers=providers)


def _load_entry_points(
    manager: pluggy.PluginManager,
    autoload: bool,
    providers: dict[str, str],
    skipped: list[str],
    pressed: threading.Event,
) -> set[str]:
    """pluggy's ``load_setuptools_entrypoints``, but one broken plugin warns instead of stopping the program,
    plugins are named ``<distribution>:<entry point>`` and a distribution can be blocked as a whole.
    Returns every name a plugin could be blocked by."""
    known: set[str] = set()
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = _distribution(ep)
        name = f"{dist}:{ep.name}"
        known |= {dist, ep.name, name}
        if manager.has_plugin(name) or manager.is_blocked(name):  # a distribution can be visible twice on sys.path
            continue
        if (dist != BUILTIN_DISTRIBUTION and not autoload) or manager.is_blocked(dist) or manager.is_blocked(ep.name):
            continue
        try:
            manager.register(ep.load(), name=name)
        except BaseException as error:  # a broken plugin must not take the program down, nor exit it
            _reraise_user_interrupt(error, pressed)
            _skip(skipped, name, f"failed to load ({type(error).__name__}: {error})")
            continue
        providers[name] = dist
    return known


def hook_calls(manager: pluggy.PluginManager, hook_name: str, **kwargs: Any) -> list[tuple[str, Callable[[], list]]]:
    """A hook as one pluggy call per implementing plugin, in registration order: ``(plugin name, call)``, so
    every result (``[result]``, or ``[]`` for None) and every error belongs to one plugin."""
    impls = getattr(manager.hook, hook_name).get_hookimpls()
    calls = []
    for impl in impls:
        alone = manager.subset_hook_caller(hook_name, remove_plugins=[o.plugin for o in impls if o is not impl])
        calls.append((impl.plugin_name, partial(alone, **kwargs)))
    return calls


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


@contextmanager
def plugin_code(plugin: str, what: str, remedy: str) -> Iterator[None]:
    """Run plugin code (``what``: the hook or method) so that anything it raises, ``SystemExit`` and a
    ``KeyboardInterrupt`` of its own included, becomes a ``PluginRunError`` naming ``plugin`` and saying
    ``remedy``; a Ctrl-C the user presses meanwhile goes to the handler in place (a run's: stop after the step)."""
    with _user_interrupt() as pressed:
        try:
            yield
        except BaseException as error:
            _reraise_user_interrupt(error, pressed)
            why = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
            raise PluginRunError(f"plugin '{plugin}' failed in {what} ({why}); stopped: {remedy}") from error


def _reraise_user_interrupt(error: BaseException, pressed: threading.Event) -> None:
    if isinstance(error, KeyboardInterrupt) and pressed.is_set():
        raise error


def _skip_unknown_hooks(manager: pluggy.PluginManager, skipped: list[str]) -> None:
    """pluggy's ``check_pending`` until it passes: each plugin it names (a ``@hookimpl`` named after no hook
    spec, never called) warns with the nearest hook and is unregistered, like a plugin that fails to load."""
    specs = [name for name in vars(hookspecs) if name.startswith(f"{hookspecs.PROJECT}_")]
    while True:
        try:
            manager.check_pending()
            return
        except pluggy.PluginValidationError as error:
            name = manager.get_name(error.plugin) or repr(error.plugin)
            for caller in manager.get_hookcallers(error.plugin) or []:
                if not caller.has_spec():
                    near = difflib.get_close_matches(caller.name, specs, n=1)
                    hint = f"; did you mean '{near[0]}'?" if near else ""
                    why = f"hook '{caller.name}' is not a LetsMap hook, so it is never called{hint}"
                    _skip(skipped, name, f"{why} (a hook of another LetsMap version: @hookimpl(optionalhook=True))")
            manager.unregister(error.plugin)


def _collect(
    manager: pluggy.PluginManager, providers: dict[str, str], skipped: list[str], pressed: threading.Event
) -> Registry:
    """Ask each plugin for its specs slot by slot, so every spec is attributed to its provider."""
    builder = RegistryBuilder()
    for slot, hook_name in SLOT_HOOKS.items():
        for name, call in hook_calls(manager, hook_name):
            provider = providers.get(name, name)
            try:
                specs = [spec for result in call() for spec in result or []]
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
