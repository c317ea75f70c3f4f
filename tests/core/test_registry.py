"""The registry: lookups, near-name suggestions, duplicate providers, freezing."""

from __future__ import annotations

import pytest

from letsmap.registry import Registry, RegistryBuilder, RegistryError, UnknownKindError
from letsmap.slots import PluginSpec
from tests.core import toy_plugins


def _spec(kind: str, config=toy_plugins.ToyHead) -> PluginSpec:
    return PluginSpec(kind=kind, config=config, factory=dict)


def test_get_returns_the_registered_spec_and_provider() -> None:
    builder = RegistryBuilder()
    builder.add("head", _spec("toy_head"), "dist-a")
    registry = builder.freeze()
    entry = registry.get("head", "toy_head")
    assert (entry.slot, entry.provider, entry.spec.kind) == ("head", "dist-a", "toy_head")
    assert registry.kinds("head") == ["toy_head"]
    assert registry.kinds("backbone") == []


def test_unknown_kind_lists_valid_kinds_and_the_nearest() -> None:
    builder = RegistryBuilder()
    builder.add("backbone", _spec("toy_backbone", toy_plugins.ToyBackbone), "a")
    builder.add("backbone", _spec("toy_backbone_b", toy_plugins.ToyBackboneTwin), "a")
    with pytest.raises(UnknownKindError) as info:
        builder.freeze().get("backbone", "toy_bakbone")
    message = str(info.value)
    assert "toy_backbone, toy_backbone_b" in message
    assert "did you mean 'toy_backbone'" in message


def test_duplicate_kind_in_a_slot_names_both_providers() -> None:
    builder = RegistryBuilder()
    builder.add("head", _spec("toy_head"), "first-dist")
    builder.add("head", _spec("toy_head"), "second-dist")
    registry = builder.freeze()  # the kind is a conflict: an error only where it is used
    with pytest.raises(RegistryError, match="first-dist.*second-dist"):
        registry.get("head", "toy_head")
    assert "toy_head" not in registry.kinds("head") and "first-dist" in registry.conflicts()[0]


def test_spec_whose_config_kind_disagrees_is_rejected() -> None:
    builder = RegistryBuilder()
    with pytest.raises(RegistryError, match="expected Literal\\['other'\\]"):
        builder.add("head", _spec("other"), "dist")


def test_registry_is_read_only_and_unknown_slots_fail() -> None:
    builder = RegistryBuilder()
    builder.add("head", _spec("toy_head"), "d")
    registry: Registry = builder.freeze()
    builder.add("head", PluginSpec(kind="toy_adapter", config=toy_plugins.ToyAdapter, factory=dict), "d")
    assert registry.kinds("head") == ["toy_head"]  # freezing copied the entries
    with pytest.raises(TypeError):
        registry._entries["head"]["x"] = None  # type: ignore[index]
    with pytest.raises(RegistryError, match="unknown slot 'neck'"):
        registry.kinds("neck")  # type: ignore[arg-type]


def test_build_calls_the_factory_with_the_validated_config() -> None:
    builder = RegistryBuilder()
    builder.add("head", PluginSpec(kind="toy_head", config=toy_plugins.ToyHead, factory=lambda c: c.classes * 2), "d")
    registry = builder.freeze()
    assert registry.build("head", toy_plugins.ToyHead(classes=5)) == 10
    with pytest.raises(RegistryError, match="expects a ToyToy_HeadConfig"):
        registry.build("head", toy_plugins.ToyAdapter.model_construct(kind="toy_head"))
