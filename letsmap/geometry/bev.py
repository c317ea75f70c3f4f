"""The BEV map frame: a metric raster on the ground plane of the reference camera.

bev[r, c]: row r is the forward distance z = z_max - (r + 0.5) * res (row 0 farthest, so a
picture shows forward as up); column c is the lateral x = x_min + (c + 0.5) * res (left to right
is camera +x). Height (camera y) is collapsed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class BevSpec:
    """Size and placement of a BEV raster in the reference camera frame (metres)."""

    resolution: float  # metres per pixel
    rows: int  # forward extent / resolution
    cols: int  # lateral extent / resolution
    x_min: float  # left edge of column 0
    z_max: float  # far edge of row 0

    @property
    def x_max(self) -> float:
        return self.x_min + self.cols * self.resolution

    @property
    def z_min(self) -> float:
        return self.z_max - self.rows * self.resolution

    @classmethod
    def kitti360_skyeye(cls) -> BevSpec:
        """KITTI-360-BEV as in SkyEye: 0.0744 m/px, 704 rows (0..52.4 m), 768 cols (+-28.6 m)."""
        resolution = 0.0744
        return cls(resolution=resolution, rows=704, cols=768, x_min=-384 * resolution, z_max=704 * resolution)

    def cell_centres(self, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
        """Metric centres ``[rows, cols, 2]`` as (x, z) of every BEV cell."""
        rows = torch.arange(self.rows, device=device, dtype=dtype)
        cols = torch.arange(self.cols, device=device, dtype=dtype)
        z = self.z_max - (rows + 0.5) * self.resolution  # [rows]
        x = self.x_min + (cols + 0.5) * self.resolution  # [cols]
        return torch.stack(torch.meshgrid(x, z, indexing="xy"), dim=-1)
