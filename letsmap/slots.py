"""The slots a recipe fills and the record a plugin registers for a kind in one slot."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel

from letsmap.capabilities import Provides, Requires
from letsmap.errors import LetsMapError

Slot = Literal["backbone", "adapter", "field", "lifting", "pretext", "head", "dataset", "logger", "label_strategy"]
SLOTS: tuple[Slot, ...] = get_args(Slot)

# The hook that yields the specs of each slot (see letsmap.hookspecs).
SLOT_HOOKS: dict[Slot, str] = {
    "backbone": "letsmap_backbones",
    "adapter": "letsmap_adapters",
    "field": "letsmap_fields",
    "lifting": "letsmap_liftings",
    "pretext": "letsmap_pretexts",
    "head": "letsmap_heads",
    "dataset": "letsmap_datasets",
    "logger": "letsmap_loggers",
    "label_strategy": "letsmap_label_strategies",
}


RequiresOf = Requires | Callable[[Any], Requires]  # fixed, or computed from the validated config
NOTHING_REQUIRED, NOTHING_PROVIDED = Requires(), Provides()


class SpecError(LetsMapError, TypeError):
    """A plugin spec that cannot be registered as written (the message names its config class)."""


@dataclass(frozen=True)
class PluginSpec:
    """What a plugin registers for one kind: its typed config, its factory and what it offers.

    ``config`` must be a pydantic model with a field ``kind: Literal["<kind>"]``; ``factory``
    takes exactly one validated instance of it. ``requires`` and ``provides`` are checked across
    slots by ``recipe validate`` (``letsmap.capabilities``); ``capabilities`` is descriptive metadata
    shown by ``letsmap plugins`` and read by tests and tools (e.g. a backbone's ``strides`` and
    ``channels``). ``spec(Config, factory)`` builds one with the kind read from the config.
    """

    kind: str
    config: type[BaseModel]
    factory: Callable[[Any], Any]
    capabilities: Mapping[str, Any] = field(default_factory=dict)
    summary: str = ""
    requires: RequiresOf = NOTHING_REQUIRED
    provides: Provides = NOTHING_PROVIDED

    def requirements(self, config: BaseModel) -> Requires:
        """What this kind needs with ``config`` (an instance of ``self.config``)."""
        return self.requires(config) if callable(self.requires) else self.requires


def kind_of(config: type[BaseModel]) -> str:
    """The kind a config model names: its one-value ``kind: Literal["..."]`` field."""
    kind_field = getattr(config, "model_fields", {}).get("kind")
    values = get_args(kind_field.annotation) if kind_field is not None else ()
    if kind_field is None or get_origin(kind_field.annotation) is not Literal or len(values) != 1:
        name = getattr(config, "__name__", repr(config))
        raise SpecError(f"config {name} needs a field kind: Literal[\"<kind>\"] = \"<kind>\" naming one kind")
    return values[0]


def spec(
    config: type[BaseModel],
    factory: Callable[[Any], Any],
    summary: str = "",
    *,
    requires: RequiresOf = NOTHING_REQUIRED,
    provides: Provides = NOTHING_PROVIDED,
    capabilities: Mapping[str, Any] | None = None,
) -> PluginSpec:
    """The spec of ``config``'s kind (written once, in the config's ``kind`` literal)."""
    return PluginSpec(kind_of(config), config, factory, dict(capabilities or {}), summary, requires, provides)


@dataclass(frozen=True)
class RegisteredPlugin:
    """A spec as the registry holds it: with its slot and the distribution that provided it."""

    slot: Slot
    spec: PluginSpec
    provider: str
