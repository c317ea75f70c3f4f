"""The ``efficientnet`` backbone: EfficientNet-B0..B7, the family of SkyEye's/PoBEV's native encoders.

MBConv blocks (1x1 expand, depthwise kxk, squeeze-excitation with 1/4 of the block's input
channels, 1x1 project, residual where shapes allow), SiLU, BatchNorm eps 1e-3 / momentum 0.01,
compound scaling of widths (rounded to multiples of 8) and repeats. Outputs are the ends of
stages 3, 5 and 7 (strides 8, 16, 32); the classifier head conv is not built. Stochastic depth
is left out: it only matters when training the encoder from scratch. Masked pixels are zeroed
at the (normalised) input, as SparK does for CNNs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict
from torch import Tensor, nn

from letsmap.api import Backbone, InputMaskedBackbone, PluginSpec, hookimpl, spec

EfficientNetVariant = Literal["tiny", "b0", "b1", "b2", "b3", "b4", "b5", "b6", "b7"]
VARIANTS: tuple[str, ...] = get_args(EfficientNetVariant)
MASK_GRANULARITY = 32

# B0 stages: (expand ratio, kernel, first stride, output channels, repeats).
_B0_STAGES: tuple[tuple[int, int, int, int, int], ...] = (
    (1, 3, 1, 16, 1),
    (6, 3, 2, 24, 2),
    (6, 5, 2, 40, 2),  # stride 8
    (6, 3, 2, 80, 3),
    (6, 5, 1, 112, 3),  # stride 16
    (6, 5, 2, 192, 4),
    (6, 3, 1, 320, 1),  # stride 32
)
_OUTPUT_STAGES = (2, 4, 6)
_STEM_CHANNELS = 32

# (width multiplier, depth multiplier) per variant.
SCALING: dict[str, tuple[float, float]] = {
    "tiny": (0.25, 0.25),
    "b0": (1.0, 1.0),
    "b1": (1.0, 1.1),
    "b2": (1.1, 1.2),
    "b3": (1.2, 1.4),
    "b4": (1.4, 1.8),
    "b5": (1.6, 2.2),
    "b6": (1.8, 2.6),
    "b7": (2.0, 3.1),
}


def scale_width(channels: int, multiplier: float) -> int:
    """Channels times the multiplier, to the nearest multiple of 8, never below 90% of it."""
    scaled = channels * multiplier
    rounded = max(8, int(scaled + 4) // 8 * 8)
    return rounded + 8 if rounded < 0.9 * scaled else rounded


@dataclass(frozen=True)
class EfficientNetArch:
    width: float
    depth: float

    def stages(self) -> list[tuple[int, int, int, int, int]]:
        """The B0 stages with scaled output channels and repeats."""
        return [
            (expand, kernel, stride, scale_width(out, self.width), math.ceil(self.depth * repeats))
            for expand, kernel, stride, out, repeats in _B0_STAGES
        ]

    @property
    def channels(self) -> tuple[int, int, int]:
        stages = self.stages()
        return tuple(stages[i][3] for i in _OUTPUT_STAGES)  # type: ignore[return-value]


def conv_bn(c_in: int, c_out: int, kernel: int, stride: int = 1, groups: int = 1, act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(c_in, c_out, kernel, stride, padding=kernel // 2, groups=groups, bias=False),
        nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.01),
    ]
    return nn.Sequential(*layers, nn.SiLU(inplace=True)) if act else nn.Sequential(*layers)


class SqueezeExcite(nn.Module):
    def __init__(self, channels: int, squeezed: int) -> None:
        super().__init__()
        self.reduce = nn.Conv2d(channels, squeezed, 1)
        self.expand = nn.Conv2d(squeezed, channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        weights = self.expand(nn.functional.silu(self.reduce(x.mean((2, 3), keepdim=True))))
        return x * weights.sigmoid()


class MBConv(nn.Module):
    """Mobile inverted bottleneck with squeeze-excitation."""

    def __init__(self, c_in: int, c_out: int, expand: int, kernel: int, stride: int) -> None:
        super().__init__()
        hidden = c_in * expand
        self.expand = conv_bn(c_in, hidden, 1) if expand != 1 else nn.Identity()
        self.depthwise = conv_bn(hidden, hidden, kernel, stride, groups=hidden)
        self.se = SqueezeExcite(hidden, max(1, c_in // 4))
        self.project = conv_bn(hidden, c_out, 1, act=False)
        self.residual = stride == 1 and c_in == c_out

    def forward(self, x: Tensor) -> Tensor:
        out = self.project(self.se(self.depthwise(self.expand(x))))
        return x + out if self.residual else out


class EfficientNet(nn.Module):
    def __init__(self, arch: EfficientNetArch) -> None:
        super().__init__()
        c_in = scale_width(_STEM_CHANNELS, arch.width)
        self.stem = conv_bn(3, c_in, 3, stride=2)
        self.stages = nn.ModuleList()
        for expand, kernel, stride, c_out, repeats in arch.stages():
            blocks = []
            for b in range(repeats):
                blocks.append(MBConv(c_in, c_out, expand, kernel, stride if b == 0 else 1))
                c_in = c_out
            self.stages.append(nn.Sequential(*blocks))
        for module in self.modules():
            if isinstance(module, nn.Conv2d):  # He init over the fan-out of one group (depthwise-aware)
                out, _, kh, kw = module.weight.shape
                nn.init.normal_(module.weight, std=math.sqrt(2.0 / (out // module.groups * kh * kw)))

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.stem(x)  # [N, C, H/2, W/2]
        outputs = []
        for index, stage in enumerate(self.stages):
            x = stage(x)
            if index in _OUTPUT_STAGES:
                outputs.append(x)  # [N, C_i, H/8, W/8], [.., H/16, ..], [.., H/32, ..]
        return outputs


class EfficientNetConfig(BaseModel):
    """An EfficientNet backbone for the backbone-swap baselines (trained with them unless frozen)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["efficientnet"] = "efficientnet"
    variant: EfficientNetVariant = "b0"
    weights: Path | None = None  # LetsMap .safetensors
    strict: bool = True
    frozen: bool = False  # baselines fine-tune their native encoder; set True for the paper's protocol


def arch_of(variant: str) -> EfficientNetArch:
    return EfficientNetArch(*SCALING[variant])


def build_efficientnet(config: EfficientNetConfig) -> Backbone:
    arch = arch_of(config.variant)
    backbone = InputMaskedBackbone(EfficientNet(arch), arch.channels, MASK_GRANULARITY, config.frozen)
    return backbone.with_weights(config.weights, config.strict)


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return [
        spec(
            EfficientNetConfig,
            build_efficientnet,
            "EfficientNet-B0..B7 (MBConv + SE), stage 3/5/7 outputs at strides 8/16/32",
            capabilities={
                "strides": Backbone.strides,
                "channels": arch_of(EfficientNetConfig().variant).channels,
                "channels_by_variant": {v: arch_of(v).channels for v in VARIANTS},
                "mask_granularity": MASK_GRANULARITY,
                "variants": VARIANTS,
                "frozen_by_default": False,
            },
        )
    ]
