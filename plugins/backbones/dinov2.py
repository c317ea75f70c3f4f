"""The ``dinov2`` backbone: DINOv2 ViT/14 (official weights) + DPT-style reassembly to strides 8/16/32.

The paper uses a frozen ViT-B/14 (``vitb14``); ``vits14``/``vitl14``/``vitg14`` are the
supplement's variants, ``*_reg`` their register-token versions, ``tiny`` a 2-block model for
tests and CPU experiments. These names are presets of the architecture as data (``VitArch``);
``variant = "custom"`` takes any other one from the recipe's ``arch`` table. Weights load from
official ``.pth`` files (chunked too), HF transformers checkpoints (``.safetensors`` or ``.bin``)
and LetsMap safetensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor, nn

from letsmap.api import Backbone, PluginSpec, hookimpl, spec

from .dinov2_checkpoints import hf_to_official, is_hf_layout, is_official_layout, unchunk_blocks
from .reassembly import TokenReassembly, reassembly_channels
from .vit import PATCH_SIZE, VisionTransformer, VitArch

DinoV2Variant = Literal[
    "tiny", "tiny_reg",
    "vits14", "vitb14", "vitl14", "vitg14",
    "vits14_reg", "vitb14_reg", "vitl14_reg", "vitg14_reg",
]  # fmt: skip
VARIANTS: tuple[str, ...] = get_args(DinoV2Variant)
REGISTER_TOKENS = 4
MaskedPatches = Literal["dropped", "mask_token"]

_ARCHS: dict[str, VitArch] = {
    "tiny": VitArch(embed_dim=32, depth=2, heads=2, pos_grid=4),
    "vits14": VitArch(embed_dim=384, depth=12, heads=6),
    "vitb14": VitArch(embed_dim=768, depth=12, heads=12),
    "vitl14": VitArch(embed_dim=1024, depth=24, heads=16),
    "vitg14": VitArch(embed_dim=1536, depth=40, heads=24, ffn="swiglu"),
}


def arch_of(variant: str) -> VitArch:
    """The architecture of a preset name; ``_reg`` adds the register tokens and, as the hub's register
    models, resamples the pos-embed without the 0.1 offset and with antialiasing."""
    arch = _ARCHS[variant.removesuffix("_reg")]
    if not variant.endswith("_reg"):
        return arch
    return arch.model_copy(update={"registers": REGISTER_TOKENS, "interpolate_offset": 0.0,
                                   "interpolate_antialias": True})


def default_out_blocks(depth: int) -> tuple[int, int, int]:
    """Blocks at 1/3, 2/3 and the end of the depth (0-based), e.g. (3, 7, 11) for 12 blocks."""
    return tuple(round(depth * k / 3) - 1 for k in (1, 2, 3))  # type: ignore[return-value]


class DinoV2Config(BaseModel):
    """A DINOv2 backbone; defaults are the paper's frozen ViT-B/14."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["dinov2"] = "dinov2"
    variant: DinoV2Variant | Literal["custom"] = "vitb14"
    arch: VitArch | None = Field(None, description="the architecture when variant = 'custom' (presets: none)")
    weights: Path | None = None  # official .pth, HF .safetensors/.bin, or LetsMap .safetensors
    strict: bool = True  # refuse a checkpoint whose keys or shapes do not all match
    frozen: bool = True  # ViT frozen (paper); the reassembly layers always train
    out_blocks: tuple[int, int, int] | None = None  # 0-based blocks for strides 8/16/32
    masked_patches: MaskedPatches = Field(
        "dropped",
        description="a masked image (T-MAE): 'dropped' runs the ViT on its visible patches only, masked ones "
        "zero in the maps (the paper, Sec. 3, as MAE); 'mask_token' runs every patch, masked ones replaced by "
        "the mask token (DINOv2's own masking)",
    )

    @model_validator(mode="after")
    def _arch_and_blocks_exist(self) -> DinoV2Config:
        if (self.variant == "custom") != (self.arch is not None):
            raise ValueError("arch: give it exactly when variant = 'custom' (the presets fix their architecture)")
        depth = self.architecture().depth
        if self.out_blocks is not None and not all(0 <= b < depth for b in self.out_blocks):
            raise ValueError(f"out_blocks {self.out_blocks}: {self.variant} has blocks 0..{depth - 1}")
        return self

    def architecture(self) -> VitArch:
        return self.arch if self.arch is not None else arch_of(self.variant)

    def blocks(self) -> tuple[int, int, int]:
        return self.out_blocks or default_out_blocks(self.architecture().depth)


class DinoV2Backbone(Backbone):
    """DINOv2 encoder (``self.encoder``) + one :class:`TokenReassembly` per output stride."""

    def __init__(
        self, arch: VitArch, out_blocks: tuple[int, int, int], frozen: bool, masked_patches: MaskedPatches = "dropped"
    ) -> None:
        super().__init__(VisionTransformer(arch), reassembly_channels(arch.embed_dim), PATCH_SIZE, frozen)
        self.out_blocks, self.masked_patches = out_blocks, masked_patches
        self.neck = nn.ModuleList(TokenReassembly(arch.embed_dim, c) for c in self.channels)

    def encoder_maps(self, x: Tensor) -> list[Tensor]:
        return self.encoder(x, None, self.out_blocks)  # 3 x [N, D, H/14, W/14]: once for every neck

    def masked_encoder_maps(self, x: Tensor, mask: Tensor) -> list[Tensor]:
        drop = self.masked_patches == "dropped"
        return self.encoder(x, mask, self.out_blocks, drop_masked=drop)

    def neck_maps(
        self, maps: list[Tensor], image_size: tuple[int, int], necks: Sequence[nn.Module | None]
    ) -> list[list[Tensor]]:
        sizes = [(image_size[0] // s, image_size[1] // s) for s in self.strides]
        layers = [self.neck if neck is None else neck for neck in necks]
        return [[layer(grid, size) for layer, grid, size in zip(neck, maps, sizes, strict=True)] for neck in layers]

    def trainable_neck(self) -> nn.Module:
        return self.neck

    def adapt_checkpoint(self, state: dict[str, Tensor]) -> tuple[nn.Module, dict[str, Tensor], str]:
        """Official and HF checkpoints hold the ViT only; LetsMap ones the whole backbone."""
        if is_hf_layout(state):
            return self.encoder, hf_to_official(state), "dinov2-hf"
        if is_official_layout(state):
            state, chunked = unchunk_blocks(state)
            return self.encoder, state, "dinov2-official-chunked" if chunked else "dinov2-official"
        return super().adapt_checkpoint(state)


def build_dinov2(config: DinoV2Config) -> Backbone:
    backbone = DinoV2Backbone(config.architecture(), config.blocks(), config.frozen, config.masked_patches)
    return backbone.with_weights(config.weights, config.strict)


@hookimpl
def letsmap_backbones() -> list[PluginSpec]:
    return [
        spec(
            DinoV2Config,
            build_dinov2,
            "DINOv2 ViT/14 (official/HF weights), DPT-style reassembly to strides 8/16/32",
            capabilities={
                "strides": Backbone.strides,
                "channels": reassembly_channels(arch_of(DinoV2Config().variant).embed_dim),
                "channels_by_variant": {v: reassembly_channels(arch_of(v).embed_dim) for v in VARIANTS},
                "mask_granularity": PATCH_SIZE,
                "variants": (*VARIANTS, "custom"),
                "frozen_by_default": True,
            },
        )
    ]
