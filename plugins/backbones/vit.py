"""The DINOv2 vision transformer, with the official module names so official checkpoints load as is.

Pre-norm blocks with LayerScale, qkv bias, LayerNorm eps 1e-6, an MLP (or SwiGLU for ViT-g)
with ratio 4, optional register tokens (token order: cls, registers, patches; no positional
embedding on registers), and a ``[1, D]`` mask token that replaces masked patch tokens before the
positional embedding is added. Attention goes through ``F.scaled_dot_product_attention``.

A masked image runs in one of two ways (``VisionTransformer.forward``'s ``drop_masked``): every
patch, masked ones replaced by the mask token (DINOv2's iBOT masking, HF's ``bool_masked_pos``), or,
as MAE does, the visible patches only (with the cls and register tokens and their own positions),
their outputs put back in the grid and the masked patches zero there: attention over a quarter of
the tokens at a mask ratio of 0.75.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import Tensor, nn

PATCH_SIZE = 14
LAYER_NORM_EPS = 1e-6


class VitArch(BaseModel):
    """Every architectural setting of one DINOv2 model (a recipe's ``variant = "custom"`` gives them)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    embed_dim: int = Field(ge=1)
    depth: int = Field(ge=1)
    heads: int = Field(ge=1)
    ffn: Literal["mlp", "swiglu"] = "mlp"
    registers: int = Field(0, ge=0)
    pos_grid: int = Field(37, ge=1, description="side of the square pos-embed grid (official img_size 518 / 14)")
    interpolate_offset: float = Field(0.1, ge=0, description="pos-embed resampling scale (n + offset) / M; 0: size n")
    interpolate_antialias: bool = False
    layer_scale_init: float = 1e-5

    @model_validator(mode="after")
    def _heads_divide_the_width(self) -> VitArch:
        if self.embed_dim % self.heads:
            raise ValueError(f"embed_dim {self.embed_dim} is not a multiple of heads {self.heads}")
        return self


def interpolate_pos_embed(pos_embed: Tensor, grid: tuple[int, int], offset: float, antialias: bool) -> Tensor:
    """Resample ``pos_embed [1, 1 + M*M, D]`` to a ``grid = (h, w)`` patch grid, as DINOv2 does.

    Bicubic in float32. With ``offset`` the scale factors are ``((h + offset)/M, (w + offset)/M)``
    (so source sample positions differ from a plain resize to ``(h, w)``); with offset 0 the
    target size is given directly. An ``M x M`` grid is returned unchanged.
    """
    cls_pos, patch_pos = pos_embed[:, :1], pos_embed[:, 1:]
    m, dim, (h, w) = math.isqrt(patch_pos.shape[1]), pos_embed.shape[-1], grid
    if (h, w) == (m, m):
        return pos_embed
    square = patch_pos.float().reshape(1, m, m, dim).permute(0, 3, 1, 2)  # [1, D, M, M]
    if offset:
        scale = ((h + offset) / m, (w + offset) / m)
        resampled = F.interpolate(square, scale_factor=scale, mode="bicubic", antialias=antialias)
    else:
        resampled = F.interpolate(square, size=(h, w), mode="bicubic", antialias=antialias)
    if tuple(resampled.shape[-2:]) != (h, w):
        raise RuntimeError(f"pos-embed resampling gave {tuple(resampled.shape[-2:])}, wanted {(h, w)}")
    patch_pos = resampled.permute(0, 2, 3, 1).reshape(1, h * w, dim)
    return torch.cat([cls_pos.float(), patch_pos], dim=1).to(pos_embed.dtype)


class PatchEmbed(nn.Module):
    """Non-overlapping 14x14 patches -> tokens."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=PATCH_SIZE, stride=PATCH_SIZE)

    def forward(self, x: Tensor) -> Tensor:
        height, width = x.shape[-2:]
        if height % PATCH_SIZE or width % PATCH_SIZE:  # as the official PatchEmbed: never drop a remainder
            raise ValueError(f"image size {height}x{width} is not a multiple of the {PATCH_SIZE} px ViT patch")
        return self.proj(x)  # [N, 3, H, W] -> [N, D, H/14, W/14]


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, keys: Tensor | None = None) -> Tensor:
        """Tokens ``[N, T, D]``; ``keys [N, 1, 1, T]`` bool: which tokens are attended to (None: all)."""
        n, t, d = x.shape
        # dense [3, N, heads, T, D/heads]: SDPA's CPU kernels run a few % faster than on strided views
        q, k, v = self.qkv(x).view(n, t, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4).contiguous()
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=keys)  # [N, heads, T, D/heads]
        return self.proj(out.transpose(1, 2).reshape(n, t, d))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class SwiGLU(nn.Module):
    """Gated FFN of ViT-g: the hidden width is 2/3 of the MLP's, rounded up to a multiple of 8."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        hidden = (int(hidden * 2 / 3) + 7) // 8 * 8
        self.w12 = nn.Linear(dim, 2 * hidden)  # gate and value halves fused
        self.w3 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        gate, value = self.w12(x).chunk(2, dim=-1)
        return self.w3(F.silu(gate) * value)


class Block(nn.Module):
    def __init__(self, arch: VitArch) -> None:
        super().__init__()
        ffn = SwiGLU if arch.ffn == "swiglu" else Mlp
        self.norm1 = nn.LayerNorm(arch.embed_dim, eps=LAYER_NORM_EPS)
        self.attn = Attention(arch.embed_dim, arch.heads)
        self.ls1 = LayerScale(arch.embed_dim, arch.layer_scale_init)
        self.norm2 = nn.LayerNorm(arch.embed_dim, eps=LAYER_NORM_EPS)
        self.mlp = ffn(arch.embed_dim, 4 * arch.embed_dim)
        self.ls2 = LayerScale(arch.embed_dim, arch.layer_scale_init)

    def forward(self, x: Tensor, keys: Tensor | None = None) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), keys))
        return x + self.ls2(self.mlp(self.norm2(x)))


class VisionTransformer(nn.Module):
    """DINOv2 ViT/14 returning the final-normed patch tokens of chosen blocks as grids."""

    def __init__(self, arch: VitArch) -> None:
        super().__init__()
        self.arch = arch
        dim = arch.embed_dim
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + arch.pos_grid**2, dim))
        self.register_tokens = nn.Parameter(torch.zeros(1, arch.registers, dim)) if arch.registers else None
        self.mask_token = nn.Parameter(torch.zeros(1, dim))
        self.patch_embed = PatchEmbed(dim)
        self.blocks = nn.ModuleList(Block(arch) for _ in range(arch.depth))
        self.norm = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self._init_weights()

    def _init_weights(self) -> None:
        """Random init in the spirit of the official one (real use loads pretrained weights)."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        if self.register_tokens is not None:
            nn.init.normal_(self.register_tokens, std=1e-6)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.trunc_normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)

    def embed(self, x: Tensor, mask: Tensor | None) -> Tensor:
        """Images ``[N, 3, H, W]`` (+ mask ``[N, H/14, W/14]``) -> tokens ``[N, 1 + R + h*w, D]``."""
        patches = self.patch_embed(x)  # [N, D, h, w]
        n, _, h, w = patches.shape
        tokens = patches.flatten(2).transpose(1, 2)  # [N, h*w, D]
        if mask is not None:
            tokens = torch.where(mask.reshape(n, h * w, 1), self.mask_token.to(tokens.dtype)[None], tokens)
        tokens = torch.cat([self.cls_token.expand(n, -1, -1), tokens], dim=1)
        arch = self.arch
        tokens = tokens + interpolate_pos_embed(
            self.pos_embed, (h, w), arch.interpolate_offset, arch.interpolate_antialias
        )
        if self.register_tokens is not None:
            registers = self.register_tokens.expand(n, -1, -1)
            tokens = torch.cat([tokens[:, :1], registers, tokens[:, 1:]], dim=1)
        return tokens

    def forward(
        self, x: Tensor, mask: Tensor | None, blocks: Sequence[int], drop_masked: bool = False
    ) -> list[Tensor]:
        """Final-normed patch tokens after each of ``blocks`` (0-based), as ``[N, D, H/14, W/14]``.

        With ``drop_masked`` the blocks see the visible patches of ``mask`` only and the masked ones are
        zero in the grids; otherwise masked patches are the mask token. Blocks after the last requested
        one are not run.
        """
        n, _, height, width = x.shape
        h, w = height // PATCH_SIZE, width // PATCH_SIZE
        prefix = 1 + self.arch.registers  # cls and register tokens
        dropped = drop_masked and mask is not None
        tokens = self.embed(x, None if dropped else mask)
        keys = patches = real = None
        if dropped:
            patches, real = visible_patches(mask)
            patches = patches[..., None].expand(-1, -1, tokens.shape[-1])  # [N, V, D]
            tokens = torch.cat([tokens[:, :prefix], tokens[:, prefix:].gather(1, patches)], dim=1)  # [N, prefix + V, D]
            if not bool(real.all()):  # images with fewer visible patches: their padding is never attended to
                keys = F.pad(real, (prefix, 0), value=True)[:, None, None]  # [N, 1, 1, prefix + V]
        wanted, grids = set(blocks), {}
        for index, block in enumerate(self.blocks[: max(blocks) + 1]):
            tokens = block(tokens, keys)
            if index in wanted:
                patch_tokens = self.norm(tokens[:, prefix:])  # [N, h*w, D], or [N, V, D] visible ones
                if dropped:
                    visible = patch_tokens.masked_fill(~real[..., None], 0.0)  # padding -> masked patches: zero
                    patch_tokens = patch_tokens.new_zeros(n, h * w, patch_tokens.shape[-1]).scatter(1, patches, visible)
                grids[index] = patch_tokens.transpose(1, 2).reshape(n, -1, h, w)
        return [grids[index] for index in blocks]


def visible_patches(mask: Tensor) -> tuple[Tensor, Tensor]:
    """The visible patches of a mask ``[N, h, w]`` (True = masked), in raster order: indices ``[N, V]`` into the
    ``h * w`` patches and whether each is visible ``[N, V]`` bool, V the most any image has (an image with fewer
    is padded with masked patches, marked False)."""
    hidden = mask.flatten(1)  # [N, h*w]
    counts = (~hidden).sum(dim=1)  # [N]
    order = torch.argsort(hidden.to(torch.uint8), dim=1, stable=True)[:, : int(counts.max())]  # visible first
    return order, torch.arange(order.shape[1], device=mask.device) < counts[:, None]
