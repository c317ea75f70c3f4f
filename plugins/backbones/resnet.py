"""The ``resnet`` backbone: ResNet-18/34/50/101 giving C3, C4, C5 (strides 8, 16, 32), or from C2 or C1 on.

``finest_stride = 4`` adds layer1's output (C2, stride 4), ``finest_stride = 2`` also the stem's
(C1, stride 2, before the max pool), so the adapters and the lifting can work on finer maps: a small
image's far ground spans few rows, and at stride 8 one feature row holds more than half the BEV map
(bench/lifting_ceiling.py measures what each stride can carry). An adapter's ``strides`` picks the
levels it reads.

Module names follow torchvision's ResNet (``conv1``, ``bn1``, ``layerK.M.convJ``,
``downsample``; stride on the 3x3 conv of a bottleneck), so a torchvision ImageNet state dict
loads into ``encoder``; its classifier ``fc.*`` is dropped because no output uses it. Masked
pixels are zeroed at the (normalised) input, as SparK does for CNNs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict
from torch import Tensor, nn

from letsmap.api import Backbone, InputMaskedBackbone, PluginSpec, hookimpl, spec

ResNetVariant = Literal["tiny", "resnet18", "resnet34", "resnet50", "resnet101"]
VARIANTS: tuple[str, ...] = get_args(ResNetVariant)
MASK_GRANULARITY = 32  # by default one mask cell per C5 position (SparK)
MaskGranularity = Literal[8, 16, 32]


@dataclass(frozen=True)
class ResNetArch:
    bottleneck: bool
    blocks: tuple[int, int, int, int]
    width: int = 64  # channels of the stem and of layer1's 3x3 convs

    def channels(self, finest_stride: int = 8) -> tuple[int, ...]:
        """Output channels of the stem and layer1..4 (C1..C5, strides 2..32) from ``finest_stride`` on."""
        expansion = 4 if self.bottleneck else 1
        every = (self.width, *(self.width * 2**k * expansion for k in range(4)))
        return every[LEVEL_STRIDES.index(finest_stride):]


LEVEL_STRIDES = (2, 4, 8, 16, 32)  # C1 (the stem) .. C5

ARCHS: dict[str, ResNetArch] = {
    "tiny": ResNetArch(bottleneck=False, blocks=(1, 1, 1, 1), width=8),
    "resnet18": ResNetArch(bottleneck=False, blocks=(2, 2, 2, 2)),
    "resnet34": ResNetArch(bottleneck=False, blocks=(3, 4, 6, 3)),
    "resnet50": ResNetArch(bottleneck=True, blocks=(3, 4, 6, 3)),
    "resnet101": ResNetArch(bottleneck=True, blocks=(3, 4, 23, 3)),
}


def conv_bn(c_in: int, c_out: int, kernel: int, stride: int = 1) -> tuple[nn.Conv2d, nn.BatchNorm2d]:
    return nn.Conv2d(c_in, c_out, kernel, stride, padding=kernel // 2, bias=False), nn.BatchNorm2d(c_out)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, c_in: int, width: int, stride: int) -> None:
        super().__init__()
        self.conv1, self.bn1 = conv_bn(c_in, width, 3, stride)
        self.conv2, self.bn2 = conv_bn(width, width, 3)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = shortcut(c_in, width, stride)

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + (x if self.downsample is None else self.downsample(x)))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, c_in: int, width: int, stride: int) -> None:
        super().__init__()
        self.conv1, self.bn1 = conv_bn(c_in, width, 1)
        self.conv2, self.bn2 = conv_bn(width, width, 3, stride)
        self.conv3, self.bn3 = conv_bn(width, width * 4, 1)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = shortcut(c_in, width * 4, stride)

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + (x if self.downsample is None else self.downsample(x)))


def shortcut(c_in: int, c_out: int, stride: int) -> nn.Sequential | None:
    """Projection shortcut (1x1 conv + BN) where the shape changes, identity otherwise."""
    return None if stride == 1 and c_in == c_out else nn.Sequential(*conv_bn(c_in, c_out, 1, stride))


class ResNet(nn.Module):
    """Stem (stride 2, then a max pool) + four stages; returns the outputs of stages 2-4 (strides 8,
    16, 32), with ``finest_stride = 4`` also stage 1's (stride 4) first, with 2 also the stem's."""

    def __init__(self, arch: ResNetArch, finest_stride: int = 8) -> None:
        super().__init__()
        self.finest_stride = finest_stride
        block = Bottleneck if arch.bottleneck else BasicBlock
        self.conv1 = nn.Conv2d(3, arch.width, 7, 2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(arch.width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, padding=1)
        c_in = arch.width
        for index, count in enumerate(arch.blocks):
            width, stride = arch.width * 2**index, 1 if index == 0 else 2
            stage = []
            for b in range(count):
                stage.append(block(c_in, width, stride if b == 0 else 1))
                c_in = width * block.expansion
            self.add_module(f"layer{index + 1}", nn.Sequential(*stage))
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: Tensor) -> list[Tensor]:
        c1 = self.relu(self.bn1(self.conv1(x)))  # [N, C1, H/2, W/2]
        c2 = self.layer1(self.maxpool(c1))  # [N, C2, H/4, W/4]
        c3 = self.layer2(c2)  # [N, C3, H/8, W/8]
        c4 = self.layer3(c3)  # [N, C4, H/16, W/16]
        maps = [c1, c2, c3, c4, self.layer4(c4)]  # + [N, C5, H/32, W/32]
        return maps[LEVEL_STRIDES.index(self.finest_stride):]


class ResNetConfig(BaseModel):
    """A ResNet backbone for the backbone-swap baselines (trained with them unless frozen)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["resnet"] = "resnet"
    variant: ResNetVariant = "resnet50"
    weights: Path | None = None  # torchvision ImageNet .pth or LetsMap .safetensors
    strict: bool = True
    frozen: bool = False  # baselines fine-tune their native encoder; set True for the paper's protocol
    finest_stride: Literal[2, 4, 8] = 8  # 4: also return C2, 2: also C1, for adapters (and a lifting) at that stride
    # Pixels per mask cell. Masking zeroes input pixels, so a cell finer than C5 leaks nothing; it gives a
    # small image more mask cells (64x192 at 32: 12 cells, at 16: 48) for T-MAE's mask_patch to use. A masked
    # adapter resizes the mask to coarser maps by nearest, so there a position follows one of its cells.
    mask_granularity: MaskGranularity = MASK_GRANULARITY


class ResNetBackbone(InputMaskedBackbone):
    """A ResNet that also reads torchvision state dicts."""

    def __init__(
        self, arch: ResNetArch, frozen: bool, finest_stride: int = 8, mask_granularity: int = MASK_GRANULARITY
    ) -> None:
        strides = LEVEL_STRIDES[LEVEL_STRIDES.index(finest_stride):]
        super().__init__(ResNet(arch, finest_stride), arch.channels(finest_stride), mask_granularity, frozen, strides)

    def adapt_checkpoint(self, state: dict[str, Tensor]) -> tuple[nn.Module, dict[str, Tensor], str]:
        """A torchvision state dict (``conv1.weight`` at top level) loads into the encoder."""
        if "conv1.weight" in state:
            return self.encoder, {k: v for k, v in state.items() if not k.startswith("fc.")}, "torchvision"
        return super().adapt_checkpoint(state)


def build_resnet(config: ResNetConfig) -> Backbone:
    backbone = ResNetBackbone(ARCHS[config.variant], config.frozen, config.finest_stride, config.mask_granularity)
    return backbone.with_weights(config.weights, config.strict)


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return [
        spec(
            ResNetConfig,
            build_resnet,
            "ResNet-18/34/50/101 (torchvision layout), C3-C5 at strides 8/16/32 (finest_stride 4 or 2: from C2 or C1)",
            capabilities={
                "strides": Backbone.strides,
                "finest_strides": [2, 4, 8],
                "channels": ARCHS[ResNetConfig().variant].channels(),
                "channels_by_variant": {v: ARCHS[v].channels() for v in VARIANTS},
                "mask_granularity": MASK_GRANULARITY,  # the default config's
                "mask_granularities": get_args(MaskGranularity),  # what mask_granularity may be set to
                "variants": VARIANTS,
                "frozen_by_default": False,
            },
        )
    ]
