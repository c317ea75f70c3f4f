"""PanopticBEV's dense transformer (the ``dense_transformer`` lifting): the flat pathway's ground geometry solved by
hand, the vertical pathway's shapes, the broadcast BEV map, and one step of the synthetic PoBEV recipe via the CLI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from letsmap import cli
from letsmap.builtins.lifting.dense_transformer import (
    DenseTransformerConfig,
    VerticalPathway,
    build_dense_transformer,
    ground_pixels,
    inverse_perspective_map,
    pixel_ground,
    polar_to_grid,
)
from letsmap.geometry.voxels import VoxelGridSpec, collapse_bev
from letsmap.parts import FeatureMap
from tests.data.kitti360_rig import CAM_TO_POSE, IMAGE_00_K, IMAGE_00_SIZE

REPO = Path(__file__).resolve().parents[2]
HEIGHT, PITCH = 1.55, 5.64  # the plugin's defaults: KITTI-360's image_00
K = torch.tensor(IMAGE_00_K, dtype=torch.float32)[None]  # [1, 3, 3] of the 376 x 1408 image
GRID = VoxelGridSpec(voxel_size=0.5, nx=32, ny=4, nz=40, x_min=-8.0, y_min=-1.0, z_min=0.0)  # +-8 m, 0-20 m


def level_ground_point_in_camera(x: float, forward: float, height: float, pitch_deg: float) -> torch.Tensor:
    """A ground point ``x`` right of and ``forward`` ahead of a camera ``height`` above the ground that looks down by
    ``pitch_deg``, in the camera frame: the level frame's (x, height, forward) rotated about the camera's x axis."""
    p = math.radians(pitch_deg)
    y_axis = torch.tensor([0.0, math.cos(p), -math.sin(p)], dtype=torch.float64)  # camera axes in the level frame
    z_axis = torch.tensor([0.0, math.sin(p), math.cos(p)], dtype=torch.float64)
    level = torch.tensor([x, height, forward], dtype=torch.float64)
    return torch.stack([level[0], y_axis @ level, z_axis @ level]).float()


def pixel_of(point: torch.Tensor) -> torch.Tensor:
    """The pinhole projection of a camera-frame point with image_00's intrinsics, written out: ``[2]``."""
    fx, fy, cx, cy = IMAGE_00_K[0, 0], IMAGE_00_K[1, 1], IMAGE_00_K[0, 2], IMAGE_00_K[1, 2]
    return torch.tensor([fx * point[0] / point[2] + cx, fy * point[1] / point[2] + cy])


def coordinate_image(height: int, width: int) -> torch.Tensor:
    """Features ``[1, 2, H, W]`` holding each pixel's own (u, v): bilinear samples of it are the sampled position."""
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32),
                          indexing="ij")
    return torch.stack([u, v])[None]


def test_the_default_pitch_and_height_are_kitti360_image_00s() -> None:
    rotation = np.reshape(CAM_TO_POSE["image_00"], (3, 4))[:, :3]  # camera -> IMU (x forward, y right, z down)
    down_in_camera = rotation.T @ np.array([0.0, 0.0, 1.0])
    assert math.degrees(math.asin(down_in_camera[2])) == pytest.approx(PITCH, abs=0.01)  # the optical axis looks down
    config = DenseTransformerConfig()
    assert (config.camera_height, config.camera_pitch) == (HEIGHT, PITCH)


@pytest.mark.parametrize("x, forward", [(2.3, 12.7), (-5.1, 4.2), (0.0, 18.9)])
def test_a_ground_point_seen_at_a_pixel_maps_to_that_pixel_and_back(x: float, forward: float) -> None:
    point = level_ground_point_in_camera(x, forward, HEIGHT, PITCH)
    uv = pixel_of(point)
    xz = point[[0, 2]]
    pixels, in_front = ground_pixels(xz[None], K, HEIGHT, PITCH)
    assert bool(in_front.all()) and torch.allclose(pixels[0, 0], uv, atol=1e-3)
    ground, hits = pixel_ground(uv[None, None], K, HEIGHT, PITCH)
    assert bool(hits.all()) and torch.allclose(ground[0, 0], xz, atol=1e-4)


def test_pixels_above_the_horizon_see_no_ground() -> None:
    horizon_v = IMAGE_00_K[1, 2] - IMAGE_00_K[1, 1] * math.tan(math.radians(PITCH))  # where the level ray lands
    uv = torch.tensor([[[700.0, horizon_v - 5.0], [700.0, horizon_v + 5.0]]])
    assert pixel_ground(uv, K, HEIGHT, PITCH)[1].tolist() == [[False, True]]


@pytest.mark.parametrize("row, column", [(25, 20), (12, 6), (37, 29)])
def test_ipm_puts_a_ground_point_seen_at_pixel_uv_in_the_bev_cell_of_its_metric_position(row: int, column: int) -> None:
    """The ground point at the centre of BEV cell (row, column), seen at (u, v): that cell, and no other, holds the
    feature of pixel (u, v) (the features are each pixel's own coordinates, so a cell holds where it sampled)."""
    x = GRID.x_min + (column + 0.5) * GRID.voxel_size
    z = GRID.z_min + (row + 0.5) * GRID.voxel_size  # grid layout: row k is the k-th nearest slice
    p = math.radians(PITCH)
    point = level_ground_point_in_camera(x, (z - HEIGHT * math.sin(p)) / math.cos(p), HEIGHT, PITCH)
    assert torch.allclose(point[[0, 2]], torch.tensor([x, z]), atol=1e-5)  # camera-frame (x, z) of the cell centre
    uv = pixel_of(point)
    bev, valid = inverse_perspective_map(coordinate_image(*IMAGE_00_SIZE), K, GRID, HEIGHT, PITCH)  # [1, 2, Z, X]
    assert bool(valid[0, 0, row, column])
    assert torch.allclose(bev[0, :, row, column], uv, atol=1e-2)
    distance = (bev[0] - uv[:, None, None]).norm(dim=0).where(valid[0, 0], torch.tensor(math.inf))  # [Z, X] px
    assert divmod(int(distance.argmin()), GRID.nx) == (row, column)


def test_ipm_is_invalid_where_the_ground_leaves_the_image() -> None:
    _, valid = inverse_perspective_map(coordinate_image(*IMAGE_00_SIZE), K, GRID, HEIGHT, PITCH)
    assert not bool(valid[0, 0, 0, 0])  # 8 m left at 0.25 m ahead: outside image_00's view
    assert bool(valid[0, 0, -1, GRID.nx // 2])  # straight ahead at 19.75 m


def test_the_polar_warp_reads_each_cell_at_its_column_and_depth_bin() -> None:
    width = 96
    intrinsics = torch.tensor([[[40.0, 0.0, 47.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]]])
    polar = coordinate_image(GRID.nz, width)  # [1, 2, D = Z, w]: (column, depth bin) of every polar cell
    bev = polar_to_grid(polar, intrinsics, GRID)  # [1, 2, Z, X]
    row, column = 30, 20
    x = GRID.x_min + (column + 0.5) * GRID.voxel_size
    z = GRID.z_min + (row + 0.5) * GRID.voxel_size
    assert torch.allclose(bev[0, :, row, column], torch.tensor([40.0 * x / z + 47.5, float(row)]), atol=1e-3)


def test_vertical_pathway_shapes() -> None:
    pathway = VerticalPathway(channels=8, depth_bins=6, rows=5)
    features = torch.randn(2, 8, 7, 12)  # 7 rows: resized to the 5 the row convs take
    rows = torch.nn.functional.interpolate(features, size=(5, 12), mode="bilinear", align_corners=False)
    assert list(pathway.attention(rows).shape) == [2, 1, 6, 12]  # per column, one share per depth bin
    assert list(pathway.lattice(rows).shape) == [2, 6, 4, 5, 12]  # depth bins x half the channels x rows x columns
    assert list(pathway(features).shape) == [2, 8, 6, 12]  # polar: channels x depth bins x columns


def test_the_voxels_collapse_to_the_merged_bev_map_and_both_pathways_train() -> None:
    torch.manual_seed(0)
    config = DenseTransformerConfig(channels=8, out_channels=6, depth_bins=10, rows=6)
    lifting = build_dense_transformer(config)(5)
    grid = VoxelGridSpec(voxel_size=1.0, nx=8, ny=3, nz=10, x_min=-4.0, y_min=-2.0, z_min=0.0)
    intrinsics = torch.tensor([[[24.0, 0.0, 23.5], [0.0, 24.0, 7.5], [0.0, 0.0, 1.0]]]).expand(2, 3, 3)
    features = FeatureMap(torch.randn(2, 5, 4, 12), stride=4)
    voxels = lifting(features, intrinsics, (16, 48), grid, None)
    bev = lifting.bev(features, intrinsics, (16, 48), grid)
    assert list(voxels.features.shape) == [2, 6, *grid.shape] and bool(voxels.valid.all())
    assert torch.allclose(collapse_bev(voxels.features, voxels.valid.float()), bev.flip(dims=(2,)), atol=1e-6)
    voxels.features.square().mean().backward()
    for name in ("vertical", "flat", "split_logits"):
        grads = [p.grad for p in getattr(lifting, name).parameters()]
        assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads), name


@pytest.mark.slow
def test_the_synthetic_pobev_recipe_trains_one_step_through_the_cli(tmp_path: Path) -> None:
    recipe = REPO / "recipes" / "synthetic" / "pobev.toml"
    assert recipe.read_text(encoding="utf-8").splitlines()[0].startswith("# letsmap recipe run recipes/synthetic/")
    tiny = [f'data.cache="{tmp_path / "world"}"', "data.world.sequences=2", "data.world.val_sequences=1",
            "data.world.frames=4", "data.world.height=32", "data.world.width=96", "data.world.workers=1",
            "stages.0.steps=1", "stages.0.batch_size=1"]  # fmt: skip
    out = tmp_path / "run"
    result = CliRunner().invoke(cli.app, ["--no-plugins", "recipe", "run", str(recipe),
                                          *(f"--set={s}" for s in tiny), "--out", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert (out / "checkpoints" / "finetune" / "final.safetensors").is_file()
    assert "mIoU" in (out / "eval" / "finetune.md").read_text(encoding="utf-8")
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    checkpoint, model = out / "checkpoints" / "finetune" / "final.safetensors", tmp_path / "pobev.onnx"
    exported = CliRunner().invoke(cli.app, ["--no-plugins", "export", "--checkpoint", str(checkpoint), "--out",
                                            str(model)])  # fmt: skip
    assert exported.exit_code == 0, exported.output  # the lattice's Conv3d runs in ONNX Runtime
    assert "argmax agreement 100.00%" in exported.output and model.is_file()
