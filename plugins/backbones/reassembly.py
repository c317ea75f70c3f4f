"""DPT-style reassembly of ViT patch-token grids into maps at CNN strides.

A ViT/14 has one token grid at stride 14; the adapters downstream (BiFPN, SparK-style masked
convs) want strides 8, 16 and 32. Following DPT, each of three intermediate blocks is projected
by a 1x1 conv and resampled to its stride, shallow blocks to the fine scale and deep blocks to
the coarse one. DPT's transposed/strided convs only do integer factors, and 14 -> 8, 16, 32 are
factors 1.75, 0.875 and 0.4375, so the grid is resampled bilinearly to the exact target size
(antialiased when shrinking) and a 3x3 conv then learns the detail the interpolation cannot give.
These layers are trainable even when the ViT is frozen.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class TokenReassembly(nn.Module):
    """One ViT grid ``[N, D, h, w]`` -> one map ``[N, C, H_out, W_out]``."""

    def __init__(self, dim: int, channels: int) -> None:
        super().__init__()
        self.project = nn.Conv2d(dim, channels, kernel_size=1)
        self.refine = nn.Conv2d(channels, channels, kernel_size=3, padding=1)

    def forward(self, grid: Tensor, size: tuple[int, int]) -> Tensor:
        # project first: resampling C < D channels is cheaper; then NCHW, whatever the grid's layout (a ViT's
        # token grid lies channels last): the CPU backward of the 3x3 conv and of the adapters behind it is
        # 2-2.5x slower on channels-last maps
        x = self.project(grid).contiguous()
        shrink = size[0] < x.shape[-2]
        # antialiased resampling has no bf16 kernel on CPU: resample in float32, keep the autocast dtype
        x = F.interpolate(x.float(), size=size, mode="bilinear", align_corners=False, antialias=shrink).to(x.dtype)
        return self.refine(x)


def reassembly_channels(dim: int) -> tuple[int, int, int]:
    """Channels at strides 8, 16, 32: D/4, D/2, D (wider where coarser, like a CNN pyramid)."""
    return dim // 4, dim // 2, dim
