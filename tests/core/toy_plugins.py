"""A toy plugin module with one kind in every slot, registered in-process by the core tests."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from letsmap.hookspecs import hookimpl
from letsmap.slots import PluginSpec


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _config(kind: str, **fields: tuple[type, object]) -> type[BaseModel]:
    from pydantic import create_model

    return create_model(f"Toy{kind.title()}Config", __base__=_Config, kind=(Literal[kind], kind), **fields)


ToyBackbone = _config("toy_backbone", depth=(int, Field(2, ge=1)))
ToyBackboneTwin = _config("toy_backbone_b", depth=(int, 3))
ToyAdapter = _config("toy_adapter", width=(int, 8))
ToyField = _config("toy_field")
ToyLifting = _config("toy_lifting")
ToyPretext = _config("toy_pretext", weight=(float, 1.0))
ToyHead = _config("toy_head", classes=(int, 8))
ToyDataset = _config("toy_dataset", root=(str, "nowhere"))


def _build(config: BaseModel) -> dict[str, object]:
    return {"built": config.kind, **config.model_dump()}


def _specs(*configs: type[BaseModel]) -> list[PluginSpec]:
    return [PluginSpec(kind=c.model_fields["kind"].default, config=c, factory=_build) for c in configs]


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return _specs(ToyBackbone, ToyBackboneTwin)


@hookimpl
def letsmap_adapters() -> list[PluginSpec]:
    return _specs(ToyAdapter)


@hookimpl
def letsmap_fields() -> list[PluginSpec]:
    return _specs(ToyField)


@hookimpl
def letsmap_liftings() -> list[PluginSpec]:
    return _specs(ToyLifting)


@hookimpl
def letsmap_pretexts() -> list[PluginSpec]:
    return _specs(ToyPretext)


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    return _specs(ToyHead)


@hookimpl
def letsmap_datasets() -> list[PluginSpec]:
    return _specs(ToyDataset)
