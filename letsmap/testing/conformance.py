"""``KindConformance``: the tests every registered kind passes, parametrised by the ``letsmap.testing`` pytest
plugin. Its config builds from its defaults and round-trips through its JSON Schema; what its factory
returns meets the slot's contract (``letsmap.testing.probes``) and gradients reach what it trains; a
backbone also takes every path the model takes through it (``letsmap.testing.backbone_paths``)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import pytest
import torch
from pydantic import BaseModel

from letsmap.slots import RegisteredPlugin
from letsmap.testing.backbone_paths import BACKBONE_PATHS, BackboneMaker
from letsmap.testing.plugin import loaded, registered
from letsmap.testing.probes import PROBES, TRAINED


class KindConformance:
    """Subclass it as ``Test...`` in a test module; ``providers`` picks the distributions whose kinds run."""

    providers: ClassVar[tuple[str, ...] | None] = None  # None: every registered kind
    configs: ClassVar[Mapping[str, Mapping[str, Any]]] = {}  # kind -> the fields its config has no default for

    def config(self, entry: RegisteredPlugin) -> BaseModel:
        """The kind's config from its defaults (plus ``configs[kind]``); skips a kind that needs more."""
        kind = entry.spec.kind
        given = {"kind": kind, **self.configs.get(kind, {})}
        missing = [name for name, f in entry.spec.config.model_fields.items() if f.is_required() and name not in given]
        if missing:
            pytest.skip(f"{kind}: no default for {', '.join(missing)} (set {type(self).__name__}.configs['{kind}'])")
        return entry.spec.config.model_validate(given)

    def test_every_provider_registers_kinds(self) -> None:
        found = {entry.provider for entry in registered()}
        absent = [name for name in self.providers or () if name not in found]
        skipped = [line for line in loaded().skipped if any(name in line for name in absent)]
        why = "".join(f"\n  {line}" for line in skipped) or " is it installed with its letsmap entry points?"
        assert not absent, f"no kinds registered by {', '.join(absent)}:{why}"

    def test_config_round_trips_through_its_json_schema(self, letsmap_kind: RegisteredPlugin) -> None:
        jsonschema = pytest.importorskip("jsonschema")
        config = self.config(letsmap_kind)
        data = json.loads(config.model_dump_json())
        jsonschema.validate(data, type(config).model_json_schema())
        assert type(config).model_validate(data) == config

    def test_builds_from_defaults_meets_its_contract_and_trains(
        self, letsmap_kind: RegisteredPlugin, tmp_path: Path
    ) -> None:
        """One build (a default backbone is large): the probe's contract, then gradients to every part that trains."""
        if letsmap_kind.slot not in PROBES:
            pytest.skip(f"a {letsmap_kind.slot} is built from files on disk: its own tests cover it")
        probe = PROBES[letsmap_kind.slot]
        torch.manual_seed(0)
        built = registered().build(letsmap_kind.slot, self.config(letsmap_kind))
        if letsmap_kind.slot not in TRAINED:
            probe(built, tmp_path) if letsmap_kind.slot == "logger" else probe(built)
            return
        role = (letsmap_kind.spec.provides.head_role,) if letsmap_kind.slot == "head" else ()
        part, value = probe(built, *role)  # a head is probed in the role it declares
        trained = [p for p in part.parameters() if p.requires_grad]
        if trained:  # a part without parameters (the uniform lifting) has nothing to train
            value.backward()
            assert all(p.grad is None or torch.isfinite(p.grad).all() for p in trained), "non-finite gradients"
            assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in trained), "no parameter got a gradient"


    def test_backbone_takes_every_path_of_the_model(
        self, letsmap_backbone_path: tuple[RegisteredPlugin, str], tmp_path: Path
    ) -> None:
        """One path of ``BACKBONE_PATHS`` (masked pass, both pathways, freezing, checkpoints, the model) at ``tiny``."""
        entry, path = letsmap_backbone_path
        BACKBONE_PATHS[path](BackboneMaker(entry, registered(), dict(self.configs.get(entry.spec.kind, {}))), tmp_path)
