"""An example third-party LetsMap plugin: a small CNN backbone (``small_cnn``), maps at strides 8, 16, 32.

It registers the backbone kind ``small_cnn`` through the ``letsmap`` entry-point group of its own
distribution, imports only ``letsmap.api`` and follows the backbone contract (CONTRIBUTING.md,
"Backbones"): the config carries ``variant`` (with a ``tiny`` one), ``weights``, ``strict`` and
``frozen``; the factory returns ``with_weights(...)`` of a :class:`letsmap.api.Backbone` that receives
its pretrained part, channels, mask granularity, ``frozen`` and normalisation, and implements the
encoder's maps of plain and of masked images.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict
from torch import Tensor, nn

from letsmap.api import Backbone, PluginSpec, hookimpl, mask_to_pixels, spec

SmallCnnVariant = Literal["tiny", "small"]
VARIANTS: tuple[str, ...] = get_args(SmallCnnVariant)
WIDTHS = {"tiny": (4, 8, 8, 16, 32), "small": (16, 32, 48, 96, 192)}  # per stage, strides 2, 4, 8, 16, 32
STRIDES = (8, 16, 32)  # the stages whose maps it gives
MASK_GRANULARITY = 32  # a CNN masks cells of its coarsest stride (SparK): one cell per stride-32 position
MEAN, STD = (0.5, 0.5, 0.5), (0.25, 0.25, 0.25)  # the normalisation its weights were trained with


def channels(variant: str) -> tuple[int, ...]:
    return WIDTHS[variant][-len(STRIDES):]


class SmallCnnConfig(BaseModel):
    """A small CNN backbone, trained with the model unless frozen."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["small_cnn"] = "small_cnn"
    variant: SmallCnnVariant = "small"
    weights: Path | None = None  # a LetsMap .safetensors (``save_checkpoint``, ``letsmap weights convert``)
    strict: bool = True  # refuse a weights file whose keys or shapes do not all match
    frozen: bool = False


class SmallCnn(nn.Module):
    """Five stride-2 conv-BN-ReLU stages: ``[N, 3, H, W]`` -> the last three, ``[N, C_i, H/s_i, W/s_i]``."""

    def __init__(self, widths: tuple[int, ...]) -> None:
        super().__init__()
        ins = (3, *widths[:-1])
        self.stages = nn.ModuleList(
            nn.Sequential(nn.Conv2d(i, o, 3, 2, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU())
            for i, o in zip(ins, widths, strict=True)
        )

    def forward(self, x: Tensor) -> list[Tensor]:
        maps = []
        for stage in self.stages:
            x = stage(x)
            maps.append(x)
        return maps[-len(STRIDES):]  # strides 8, 16, 32


class SmallCnnBackbone(Backbone):
    """The CNN is the pretrained part (``encoder``); no neck on top, so its maps are the feature maps."""

    def __init__(self, variant: str, frozen: bool) -> None:
        super().__init__(SmallCnn(WIDTHS[variant]), channels(variant), MASK_GRANULARITY, frozen, STRIDES, MEAN, STD)

    def encoder_maps(self, x: Tensor) -> list[Tensor]:
        return self.encoder(x)  # x: normalised [N, 3, H, W]

    def masked_encoder_maps(self, x: Tensor, mask: Tensor) -> list[Tensor]:
        """Masked cells ``[N, H/32, W/32]`` zeroed in the normalised input: the maps never see them."""
        return self.encoder(x.masked_fill(mask_to_pixels(mask, self.mask_granularity), 0.0))


def build_small_cnn(config: SmallCnnConfig) -> Backbone:
    return SmallCnnBackbone(config.variant, config.frozen).with_weights(config.weights, config.strict)


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return [
        spec(
            SmallCnnConfig,
            build_small_cnn,
            "small conv-BN-ReLU CNN, maps at strides 8/16/32 (example third-party plugin)",
            capabilities={
                "strides": STRIDES,
                "channels": channels(SmallCnnConfig().variant),
                "channels_by_variant": {v: channels(v) for v in VARIANTS},
                "mask_granularity": MASK_GRANULARITY,
                "variants": VARIANTS,
                "frozen_by_default": SmallCnnConfig().frozen,
            },
        )
    ]
