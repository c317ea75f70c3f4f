"""The frozen registry: which kinds exist in which slot, and who provides them."""

from __future__ import annotations

import difflib
from collections.abc import Iterator, Mapping
from types import MappingProxyType
from typing import Any

from letsmap.capabilities import Provides, Requires
from letsmap.errors import LetsMapError
from letsmap.slots import SLOTS, PluginSpec, RegisteredPlugin, Slot


class RegistryError(LetsMapError):
    """A registry lookup or registration that cannot succeed, with what would be valid."""


class UnknownKindError(RegistryError, KeyError):
    """A kind that no plugin registered in a slot."""

    def __init__(self, slot: str, kind: str, valid: list[str]) -> None:
        self.slot, self.kind, self.valid = slot, kind, valid
        near = nearest_kind(kind, valid)
        hint = f"; did you mean '{near}'?" if near else ""
        super().__init__(f"unknown {slot} kind '{kind}': valid kinds are {', '.join(valid) or '(none)'}{hint}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


def nearest_kind(kind: str, valid: list[str]) -> str | None:
    """The closest valid kind to a misspelled one, or None."""
    near = difflib.get_close_matches(kind, valid, n=1)
    return near[0] if near else None


class Registry:
    """Kinds per slot. Built once by the plugin manager, then read-only.

    A kind that two distributions provide (or that shadows a built-in) is in neither: it is a
    *conflict*, an error only for what uses that kind, so every other recipe and command works.
    """

    def __init__(
        self,
        entries: Mapping[Slot, Mapping[str, RegisteredPlugin]],
        conflicts: Mapping[tuple[Slot, str], str] | None = None,
    ) -> None:
        self._entries: Mapping[Slot, Mapping[str, RegisteredPlugin]] = MappingProxyType(
            {slot: MappingProxyType(dict(sorted(entries.get(slot, {}).items()))) for slot in SLOTS}
        )
        self._conflicts: Mapping[tuple[Slot, str], str] = MappingProxyType(dict(conflicts or {}))

    def conflict(self, slot: Slot, kind: str) -> str | None:
        """Why ``kind`` is unusable in ``slot`` (provided twice), or None."""
        return self._conflicts.get((slot, kind))

    def conflicts(self) -> list[str]:
        """Every conflict message, for ``letsmap plugins`` to show."""
        return list(self._conflicts.values())

    def kinds(self, slot: Slot) -> list[str]:
        """Registered kinds of one slot, sorted."""
        return list(self._slot(slot))

    def get(self, slot: Slot, kind: str) -> RegisteredPlugin:
        """The plugin registered for ``kind`` in ``slot``; UnknownKindError lists the valid ones."""
        entries = self._slot(slot)
        conflict = self.conflict(slot, kind)  # type: ignore[arg-type]
        if conflict is not None:
            raise RegistryError(conflict)
        if kind not in entries:
            raise UnknownKindError(slot, kind, list(entries))
        return entries[kind]

    def spec(self, slot: Slot, kind: str) -> PluginSpec:
        """Shorthand for ``get(slot, kind).spec``."""
        return self.get(slot, kind).spec

    def build(self, slot: Slot, config: Any) -> Any:
        """Call the factory of ``config.kind`` in ``slot`` with the validated config."""
        spec = self.spec(slot, config.kind)
        if not isinstance(config, spec.config):
            raise RegistryError(f"{slot} '{config.kind}' expects a {spec.config.__name__}, got {type(config).__name__}")
        return spec.factory(config)

    def __iter__(self) -> Iterator[RegisteredPlugin]:
        for slot in SLOTS:
            yield from self._entries[slot].values()

    def _slot(self, slot: str) -> Mapping[str, RegisteredPlugin]:
        if slot not in self._entries:
            raise RegistryError(f"unknown slot '{slot}': slots are {', '.join(SLOTS)}")
        return self._entries[slot]  # type: ignore[index]


class RegistryBuilder:
    """Collects specs while plugins load; ``freeze()`` turns them into a Registry."""

    def __init__(self) -> None:
        self._entries: dict[Slot, dict[str, RegisteredPlugin]] = {slot: {} for slot in SLOTS}
        self._providers: dict[tuple[Slot, str], list[str]] = {}

    def add(self, slot: Slot, spec: PluginSpec, provider: str) -> None:
        """Register one spec; a second provider of the same kind in a slot makes the kind a conflict."""
        check_spec(slot, spec, provider)
        self._providers.setdefault((slot, spec.kind), []).append(provider)
        self._entries[slot].setdefault(spec.kind, RegisteredPlugin(slot=slot, spec=spec, provider=provider))

    def freeze(self) -> Registry:
        conflicts = {}
        for (slot, kind), providers in self._providers.items():
            if len(providers) > 1:
                del self._entries[slot][kind]
                names = " and by ".join(f"'{p}'" for p in providers)
                conflicts[(slot, kind)] = (
                    f"{slot} kind '{kind}' is provided twice: by {names}; uninstall one of them to use it"
                )
        return Registry(self._entries, conflicts)


def check_spec(slot: Slot, spec: PluginSpec, provider: str) -> None:
    """A spec's config must be a pydantic model whose ``kind`` field is the spec's kind literal."""
    where = f"plugin '{provider}', hook for slot '{slot}'"
    if not isinstance(spec, PluginSpec):
        raise RegistryError(f"{where}: expected PluginSpec records, got {type(spec).__name__}")
    kind_field = getattr(spec.config, "model_fields", {}).get("kind")
    if kind_field is None:
        raise RegistryError(f"{where}: config {spec.config!r} of kind '{spec.kind}' has no 'kind' field")
    if kind_field.default != spec.kind:
        raise RegistryError(
            f"{where}: config {spec.config.__name__}.kind defaults to {kind_field.default!r}, "
            f"expected Literal['{spec.kind}'] = '{spec.kind}'"
        )
    if not callable(spec.factory):
        raise RegistryError(f"{where}: factory of kind '{spec.kind}' is not callable")
    if not (isinstance(spec.requires, Requires) or callable(spec.requires)) or not isinstance(spec.provides, Provides):
        raise RegistryError(
            f"{where}: kind '{spec.kind}' needs requires = Requires(...) (or a function of the config returning "
            f"one) and provides = Provides(...) from letsmap.api, got {type(spec.requires).__name__} and "
            f"{type(spec.provides).__name__}"
        )
