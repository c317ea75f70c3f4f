"""The ceilings against hand-solved scenes: a level camera over flat ground with known classes."""

from __future__ import annotations

import torch

from letsmap.engine.ceilings import (
    GEOMETRIC_CEILING,
    LIFTING_CEILING,
    ceiling_predictions,
    lifted_through_grid,
    lifted_with_true_depth,
    surface_points,
    true_class_voxels,
    true_density,
)
from letsmap.engine.metrics import BevScores
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.palette import IGNORE_INDEX

HEIGHT, WIDTH, FOCAL, CAMERA_HEIGHT = 32, 96, 40.0, 1.55
K = torch.tensor([[[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]]])
GRID = VoxelGridSpec(voxel_size=1.0, nx=16, ny=8, nz=16, x_min=-8.0, y_min=-5.0, z_min=0.0)  # y 1..2 m: ground
ROAD, SIDEWALK = 0, 1


def _ground() -> tuple[torch.Tensor, torch.Tensor]:
    """Depth of flat ground (0 above the horizon) and its classes: road left of the image centre, sidewalk right."""
    rows = torch.arange(HEIGHT, dtype=torch.float32)[:, None] - K[0, 1, 2]
    depth = torch.where(rows > 0, FOCAL * CAMERA_HEIGHT / rows.clamp(min=1e-6), torch.zeros(())).expand(HEIGHT, WIDTH)
    classes = torch.full((HEIGHT, WIDTH), ROAD, dtype=torch.int64)
    classes[:, WIDTH // 2:] = SIDEWALK
    classes[depth == 0] = IGNORE_INDEX
    return depth[None].clone(), classes[None]


def test_sub_pixel_points_lie_on_the_ground_they_were_lifted_from() -> None:
    depth, classes = _ground()
    points = surface_points(classes, depth, K, subsamples=4)
    assert points.xyz.shape == (1, HEIGHT * WIDTH * 16, 3)
    rows = torch.arange(HEIGHT).repeat_interleave(4)[:, None].expand(-1, WIDTH * 4).reshape(1, -1)
    inner = points.valid & (rows >= HEIGHT // 2 + 1) & (rows < HEIGHT - 1)  # neighbours all ground, inside
    y = points.xyz[..., 1][inner]
    # interpolated sub-pixel depths keep the points on the plane (each pixel's own depth would not)
    assert torch.allclose(y, torch.full_like(y, CAMERA_HEIGHT), atol=1e-3)


def test_true_classes_lifted_with_true_depth_land_on_their_side() -> None:
    depth, classes = _ground()
    prediction = lifted_with_true_depth(surface_points(classes, depth, K, 4), GRID, (32, 32))[0]  # 0.5 m cells
    rows = lambda z: int((GRID.z_max - z) / 0.5)  # noqa: E731
    cols = lambda x: int((x - GRID.x_min) / 0.5)  # noqa: E731
    assert prediction[rows(6.0), cols(-2.0)] == ROAD
    assert prediction[rows(6.0), cols(2.0)] == SIDEWALK
    assert prediction[rows(12.0), cols(-3.0)] == ROAD
    # far beside the camera, beyond the field of view (+-50 deg), nothing lands
    assert prediction[rows(1.5), cols(-7.0)] == IGNORE_INDEX


def test_true_density_marks_only_the_ground_voxels() -> None:
    depth, classes = _ground()
    density = true_density(surface_points(classes, depth, K, 4), GRID)  # [1, 1, Y, Z, X]
    occupied_rows = density[0, 0].sum(dim=(1, 2)).nonzero().flatten().tolist()
    assert occupied_rows == [6]  # y in [1, 2): the ground at 1.55 m below the camera
    assert density.sum() > 50


def test_true_class_voxels_hold_one_hot_classes_in_the_surface_voxels() -> None:
    depth, classes = _ground()
    points = surface_points(classes, depth, K, 4)
    voxels = true_class_voxels(classes, points, K, GRID, 1)  # [1, K, Y, Z, X]
    surface = true_density(points, GRID)
    assert torch.equal(voxels.density, surface)
    mass = voxels.features.sum(dim=1, keepdim=True)
    assert mass[surface == 0].eq(0).all() and mass[surface > 0].gt(0).any()
    assert torch.allclose(mass[(surface > 0) & voxels.valid], torch.ones(()))  # one-hot: one unit per voxel
    ground = voxels.features[0, :, 6]  # [K, Z, X], the ground's height cell
    assert ground[ROAD, 6, 5] > 0 and ground[SIDEWALK, 6, 5] == 0  # x -2.5 m, z 6.5 m: road
    assert ground[SIDEWALK, 6, 10] > 0 and ground[ROAD, 6, 10] == 0  # x +2.5 m: sidewalk


def test_the_lifting_ceiling_at_stride_one_agrees_with_the_geometric_one_near_the_camera() -> None:
    depth, classes = _ground()
    points = surface_points(classes, depth, K, 4)
    geometric = lifted_with_true_depth(points, GRID, (16, 16))
    through_grid = lifted_through_grid(classes, points, K, GRID, 1, (16, 16))
    near = (slice(16 - 10, 16 - 4), slice(5, 11))  # z 4-10 m (nearer voxel centres project below the image), x -3..3 m
    reached = geometric[0][near] != IGNORE_INDEX
    assert reached.all()
    assert torch.equal(through_grid[0][near][reached], geometric[0][near][reached])


def test_a_coarser_feature_stride_carries_less_than_a_fine_one() -> None:
    depth, classes = _ground()
    classes[classes != IGNORE_INDEX] = ROAD
    classes[:, HEIGHT // 2 + 1:, 40:50] = SIDEWALK  # a stripe narrower than one feature cell at stride 16
    truth = lifted_with_true_depth(surface_points(classes, depth, K, 4), GRID, (32, 32))
    scores = {}
    for stride in (1, 16):
        guesses = ceiling_predictions(classes, depth, K, GRID, stride, (32, 32))
        row = BevScores()
        row.update(guesses[LIFTING_CEILING], truth, None)
        scores[stride] = row.summary()["miou"]
        geometric = BevScores()
        geometric.update(guesses[GEOMETRIC_CEILING], truth, None)
        assert geometric.summary()["miou"] > 0.2  # road and sidewalk, both reached on their cells: 2 of 8 classes
    assert scores[16] < scores[1]


def test_bev_scores_count_visible_cells_apart() -> None:
    truth = torch.tensor([[[0, 0, 1, 1]]])
    visibility = torch.tensor([[[0, 0, 0, 1]]])  # the last cell is occluded
    prediction = torch.tensor([[[0, 0, 1, 0]]])  # wrong only where occluded
    scores = BevScores()
    scores.update(prediction, truth, visibility)
    summary = scores.summary()
    assert summary["bev/visible_miou"] == 2 / 8  # road and sidewalk perfect on visible cells
    assert summary["miou"] < summary["bev/visible_miou"]
    assert summary["bev/classes"] == 2
