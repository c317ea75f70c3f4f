"""The BEV raster convention: row 0 farthest, columns left to right."""

import torch

from letsmap.geometry import BevSpec


def test_cell_centres_follow_the_bev_convention() -> None:
    spec = BevSpec(resolution=0.5, rows=4, cols=6, x_min=-1.5, z_max=2.0)
    centres = spec.cell_centres()
    assert centres.shape == (4, 6, 2)
    torch.testing.assert_close(centres[0, 0], torch.tensor([-1.25, 1.75]))  # far left
    torch.testing.assert_close(centres[3, 5], torch.tensor([1.25, 0.25]))  # near right
    assert spec.z_min == 0.0 and spec.x_max == 1.5


def test_kitti360_skyeye_extent() -> None:
    spec = BevSpec.kitti360_skyeye()
    assert (spec.rows, spec.cols) == (704, 768)
    assert abs(spec.z_max - 52.3776) < 1e-9 and abs(spec.z_min) < 1e-9 and abs(spec.x_max + spec.x_min) < 1e-9
