"""The slots a recipe fills and the record a plugin registers for a kind in one slot."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from pydantic import BaseModel

Slot = Literal["backbone", "adapter", "field", "lifting", "pretext", "head", "dataset", "logger"]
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
}


@dataclass(frozen=True)
class PluginSpec:
    """What a plugin registers for one kind: its typed config, its factory and what it offers.

    ``config`` must be a pydantic model with a field ``kind: Literal["<kind>"]``; ``factory``
    takes exactly one validated instance of it. ``capabilities`` is free-form metadata shown by
    ``letsmap plugins`` and read by neighbours (e.g. a backbone's ``strides`` and ``channels``).
    """

    kind: str
    config: type[BaseModel]
    factory: Callable[[Any], Any]
    capabilities: Mapping[str, Any] = field(default_factory=dict)
    summary: str = ""


@dataclass(frozen=True)
class RegisteredPlugin:
    """A spec as the registry holds it: with its slot and the distribution that provided it."""

    slot: Slot
    spec: PluginSpec
    provider: str
