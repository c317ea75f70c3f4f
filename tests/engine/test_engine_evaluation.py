"""Evaluation: the share of labelled BEV cells that no voxel of camera 0's view covers."""

from __future__ import annotations

import torch

from letsmap.data.batch import Batch
from letsmap.engine.evaluation import unseen_labelled_cells
from letsmap.geometry import VoxelGridSpec, intrinsics_matrix

GRID = VoxelGridSpec(voxel_size=2.0, nx=8, ny=2, nz=8, x_min=-8.0, y_min=-2.0, z_min=0.0)


def test_unseen_share_counts_labelled_cells_outside_camera_0s_frustum() -> None:
    k = intrinsics_matrix(10.0, 10.0, 4.5, 4.5)  # 10 x 10 image: seen where |x| <= z / 2 and |y| <= z / 2
    bev = torch.zeros(1, 16, 16, dtype=torch.int64)  # labels at 1 m: 2 x 2 cells per voxel column
    bev[0, :, 0] = 255  # the leftmost label column is void: not counted
    batch = Batch(
        images=torch.zeros(1, 1, 2, 3, 10, 10),
        intrinsics=k.expand(1, 2, 3, 3).clone(),
        cam_to_ego=torch.eye(4).expand(1, 2, 4, 4).clone(),
        ego_poses=torch.eye(4, dtype=torch.float64).expand(1, 1, 2, 4, 4).clone(),
        sample_ids=["a;0000000000"],
        bev=bev,
    )
    centres = GRID.centres()[0]  # [Z, X, 3]; heights y = -1, 1
    x, z = centres[..., 0], centres[..., 2]
    seen = ((x.abs() <= z / 2) & (z >= 2)).flip(0)  # row 0 farthest
    seen = seen.repeat_interleave(2, 0).repeat_interleave(2, 1)  # [16, 16]
    labelled = bev[0] != 255
    unseen, total = unseen_labelled_cells(GRID, batch).tolist()
    assert total == labelled.sum().item() == 240
    assert unseen == (labelled & ~seen).sum().item()
    assert 0 < unseen < total
