"""Backbone kinds that break the contract, each in one way, registered in-process by test_contract."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, create_model
from torch import Tensor, nn

from letsmap.api import Backbone, InputMaskedBackbone, PluginSpec, hookimpl, spec


class TinyCnn(nn.Module):
    """Three strided convs: ``[N, 3, H, W]`` -> maps of ``channels`` at strides 8, 16, 32."""

    def __init__(self, channels: tuple[int, int, int]) -> None:
        super().__init__()
        widths = (3, *channels)
        self.stages = nn.ModuleList(
            nn.Conv2d(widths[i], widths[i + 1], 8 if i == 0 else 2, 8 if i == 0 else 2) for i in range(3)
        )

    def forward(self, x: Tensor) -> list[Tensor]:
        maps = []
        for stage in self.stages:
            x = stage(x)
            maps.append(x)
        return maps


def _config(kind: str) -> type[BaseModel]:
    """The fields every backbone config carries."""
    return create_model(
        f"{kind.title().replace('_', '')}Config", __config__=ConfigDict(extra="forbid"), kind=(Literal[kind], kind),
        variant=(Literal["tiny"], "tiny"), weights=(Path | None, None), strict=(bool, True), frozen=(bool, False),
    )  # fmt: skip


class DocsOnlyBackbone(Backbone):
    """Written from the old docs: the encoder's maps, but no masked encoding."""

    def encoder_maps(self, x: Tensor) -> list[Tensor]:
        return self.encoder(x)


DocsOnlyConfig, MisdeclaredConfig, LyingConfig = _config("docs_only"), _config("misdeclared"), _config("lying")


def build_docs_only(config: BaseModel) -> Backbone:
    return DocsOnlyBackbone(TinyCnn((8, 16, 32)), (8, 16, 32), 32, config.frozen).with_weights(
        config.weights, config.strict
    )


def build_cnn(config: BaseModel) -> Backbone:
    """Outputs channels 8, 16, 32 as it says; ``misdeclared``'s capabilities say otherwise."""
    return InputMaskedBackbone(TinyCnn((8, 16, 32)), (8, 16, 32), 32, config.frozen).with_weights(
        config.weights, config.strict
    )


def build_lying(config: BaseModel) -> Backbone:
    """Says channels 8, 16, 32 (what the adapters are built for), outputs 8, 16, 24."""
    return InputMaskedBackbone(TinyCnn((8, 16, 24)), (8, 16, 32), 32, config.frozen)


def _capabilities(channels: list[int]) -> dict[str, object]:
    return {"strides": (8, 16, 32), "channels_by_variant": {"tiny": channels}, "mask_granularity": 32}


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return [
        spec(DocsOnlyConfig, build_docs_only, "no masked_encoder_maps", capabilities=_capabilities([8, 16, 32])),
        spec(MisdeclaredConfig, build_cnn, "declares channels it does not output",
             capabilities=_capabilities([8, 16, 99])),
        spec(LyingConfig, build_lying, "outputs channels it does not say", capabilities=_capabilities([8, 16, 32])),
    ]  # fmt: skip
