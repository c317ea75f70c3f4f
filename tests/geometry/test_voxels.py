"""Voxel grids: centres and layout, uniform lifting, resampling, perspective and BEV collapse."""

import pytest
import torch

from letsmap.geometry import (
    BevSpec,
    VoxelGridSpec,
    collapse_bev,
    collapse_perspective,
    columns_in_view,
    intrinsics_matrix,
    lift_feature_image,
    lift_uniform,
    make_pose,
    relative_pose,
    resample_grid,
    resize_intrinsics,
)
from letsmap.geometry.voxels import _ray_sums, _sample_grid, ray_termination

SPEC = VoxelGridSpec(voxel_size=0.5, nx=6, ny=3, nz=8, x_min=-1.5, y_min=-0.5, z_min=1.0)
IDENTITY = torch.eye(4)[None]
CAMERA = intrinsics_matrix(16.0, 16.0, 15.5, 11.5)[None]  # 32 x 24 image


def translation(x: float, y: float, z: float) -> torch.Tensor:
    return make_pose(torch.eye(3), torch.tensor([x, y, z]))[None]


def test_centres_layout_is_y_z_x_with_xyz_coordinates() -> None:
    centres = SPEC.centres()
    assert centres.shape == (3, 8, 6, 3) and SPEC.shape == (3, 8, 6)
    torch.testing.assert_close(centres[0, 0, 0], torch.tensor([-1.25, -0.25, 1.25]))
    torch.testing.assert_close(centres[2, 7, 5], torch.tensor([1.25, 0.75, 4.75]))


def test_normalise_maps_centres_like_pixels_and_extent_to_unit_cube() -> None:
    coords = SPEC.normalise(SPEC.centres())
    torch.testing.assert_close(coords[1, 3, 0], torch.tensor([1 / 6 - 1, 7 / 8 - 1, 0.0]))  # (x_n, z_n, y_n)
    corners = SPEC.normalise(torch.tensor([[SPEC.x_min, SPEC.y_min, SPEC.z_min], [SPEC.x_max, SPEC.y_max, SPEC.z_max]]))
    torch.testing.assert_close(corners, torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))


def test_bev_spec_derivation_and_skyeye_grid() -> None:
    assert SPEC.bev_spec() == BevSpec(resolution=0.5, rows=8, cols=6, x_min=-1.5, z_max=5.0)
    assert SPEC.bev_spec(upsample=4) == BevSpec(resolution=0.125, rows=32, cols=24, x_min=-1.5, z_max=5.0)
    skyeye = VoxelGridSpec.kitti360_skyeye()
    assert skyeye.shape == (34, 88, 96)
    assert skyeye.bev_spec(upsample=8) == BevSpec.kitti360_skyeye()


def test_collapse_bev_layout_matches_the_bev_spec_cell_centres() -> None:
    centres = SPEC.centres().permute(3, 0, 1, 2)[None]  # [1, 3, Y, Z, X]: features = coordinates
    bev = collapse_bev(centres)  # [1, 3, rows, cols]
    cells = SPEC.bev_spec().cell_centres()  # [rows, cols, (x, z)]
    assert bev.shape == (1, 3, 8, 6)
    torch.testing.assert_close(bev[0, 0], cells[..., 0])
    torch.testing.assert_close(bev[0, 2], cells[..., 1])
    torch.testing.assert_close(bev[0, 1], torch.full((8, 6), 0.25))  # mean height


def test_collapse_bev_weighted_mean_ignores_zero_weight_voxels() -> None:
    volume = torch.zeros(1, 1, *SPEC.shape)
    volume[:, :, 0] = 6.0  # top slice
    weights = torch.zeros(1, 1, *SPEC.shape)
    weights[:, :, 0] = 1.0
    torch.testing.assert_close(collapse_bev(volume, weights), torch.full((1, 1, 8, 6), 6.0))
    torch.testing.assert_close(collapse_bev(volume), torch.full((1, 1, 8, 6), 2.0))


def test_lift_uniform_takes_the_feature_at_each_projected_centre() -> None:
    features = torch.arange(12.0).expand(1, 1, 8, 12).clone()  # value = column u of an 8 x 12 map
    camera = resize_intrinsics(CAMERA, (24, 32), (8, 12))  # fx = 6, cx = 5.5 at the feature stride
    lifted = lift_uniform(features, camera, IDENTITY, SPEC)
    assert lifted.values.shape == (1, 1, 3, 8, 6) and lifted.valid.shape == (1, 1, 3, 8, 6)
    centres = SPEC.centres()
    u = 6.0 * centres[..., 0] / centres[..., 2] + 5.5  # hand projection of every centre
    inside = (u >= -0.5) & (u <= 11.5) & ((6.0 * centres[..., 1] / centres[..., 2]).abs() <= 4.0)
    assert torch.equal(lifted.valid[0, 0], inside)
    expected = u.clamp(0, 11) * inside  # border padding between the outermost centre and the edge
    torch.testing.assert_close(lifted.values[0, 0], expected)


def test_lift_uniform_marks_voxels_behind_a_moved_camera_invalid() -> None:
    # a camera 3 m ahead of the reference sees only voxels with z > 3
    lifted = lift_uniform(torch.ones(1, 2, 24, 32), CAMERA, translation(0.0, 0.0, -3.0), SPEC)
    behind = SPEC.centres()[..., 2] <= 3.0
    assert not lifted.valid[0, 0][behind].any()
    assert (lifted.values[0, :, behind] == 0).all()


def test_lift_feature_image_scales_full_image_intrinsics_and_lifts_the_visible_share() -> None:
    features = torch.arange(12.0).expand(1, 1, 8, 12).clone()  # value = column u of an 8 x 12 map (stride 2.67)
    visible = torch.ones(1, 1, 8, 12, dtype=torch.bool)
    visible[..., 6:] = False  # the right half of the image was masked
    lifted, valid, share = lift_feature_image(features, visible, CAMERA, (24, 32), SPEC)
    reference = lift_uniform(features, resize_intrinsics(CAMERA, (24, 32), (8, 12)), IDENTITY, SPEC)
    torch.testing.assert_close(lifted, reference.values)
    assert torch.equal(valid, reference.valid)
    centres = SPEC.centres()
    u = 6.0 * centres[..., 0] / centres[..., 2] + 5.5  # hand projection at the feature stride (fx = 6, cx = 5.5)
    expected = (6.0 - u).clamp(0, 1) * valid[0, 0]  # 1 up to column 5, 0 from column 6, linear between
    torch.testing.assert_close(share[0, 0], expected)
    assert lift_feature_image(features, None, CAMERA, (24, 32), SPEC)[2] is None


def test_resample_identity_is_identity() -> None:
    volume = torch.rand(2, 4, *SPEC.shape)
    resampled = resample_grid(volume, SPEC, IDENTITY.expand(2, 4, 4))
    torch.testing.assert_close(resampled.values, volume)
    assert resampled.valid.all()


def test_resample_by_one_voxel_shifts_by_one_voxel_along_each_axis() -> None:
    volume = torch.rand(1, 2, *SPEC.shape)
    step = SPEC.voxel_size
    for axis, offset in ((4, (step, 0.0, 0.0)), (2, (0.0, step, 0.0)), (3, (0.0, 0.0, step))):
        resampled = resample_grid(volume, SPEC, translation(*offset))  # target voxel i reads source i + 1
        kept = volume.shape[axis] - 1
        torch.testing.assert_close(resampled.values.narrow(axis, 0, kept), volume.narrow(axis, 1, kept))
        assert resampled.valid.narrow(axis, 0, kept).all() and not resampled.valid.narrow(axis, kept, 1).any()
        assert (resampled.values.narrow(axis, kept, 1) == 0).all()


def test_resample_into_a_future_pose_uses_the_relative_pose() -> None:
    # the camera drives one voxel forward: what was at z + s in frame 0 is at z in frame 1
    pose_0 = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([10.0, 0.0, 100.0], dtype=torch.float64))
    pose_1 = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([10.0, 0.0, 100.5], dtype=torch.float64))
    volume = torch.rand(1, 1, *SPEC.shape)
    warped = resample_grid(volume, SPEC, relative_pose(pose_1, pose_0)[None])
    torch.testing.assert_close(warped.values[:, :, :, :-1], volume[:, :, :, 1:])


def test_resample_into_another_spec_takes_the_overlapping_voxels() -> None:
    target = VoxelGridSpec(voxel_size=0.5, nx=2, ny=1, nz=2, x_min=-0.5, y_min=0.0, z_min=2.0)
    volume = torch.rand(1, 1, *SPEC.shape)
    resampled = resample_grid(volume, SPEC, IDENTITY, target_spec=target)
    # target x cells start at source column 2, y at row 1, z at slice 2
    torch.testing.assert_close(resampled.values, volume[:, :, 1:2, 2:4, 2:4])


def test_lift_then_collapse_perspective_of_a_constant_returns_the_constant() -> None:
    lifted = lift_uniform(torch.full((1, 3, 24, 32), 0.7), CAMERA, IDENTITY, SPEC)
    depths = torch.linspace(0.5, 6.0, 23)
    collapsed = collapse_perspective(lifted.values, SPEC, CAMERA, IDENTITY, (24, 32), depths, lifted.valid.float())
    assert collapsed.values.shape == (1, 3, 24, 32) and collapsed.valid.shape == (1, 1, 24, 32)
    valid = collapsed.valid.expand_as(collapsed.values)
    torch.testing.assert_close(collapsed.values[valid], torch.full_like(collapsed.values[valid], 0.7))
    # rays through the grid: x / z stays within [-1.5, 1.5] / [1, 5] near z = 5 -> about u in 15.5 +- 16 * 1.5 / 5
    assert collapsed.valid[0, 0, 10:14, 12:20].all()
    chunked = collapse_perspective(
        lifted.values, SPEC, CAMERA, IDENTITY, (24, 32), depths, lifted.valid.float(), chunk_size=100
    )
    torch.testing.assert_close(chunked.values, collapsed.values)
    assert torch.equal(chunked.valid, collapsed.valid)


def test_collapse_perspective_misses_rays_that_never_cross_the_grid() -> None:
    # a grid far to the right (x in [3, 6]) is out of reach for rays pointing left of the centre
    right = VoxelGridSpec(voxel_size=0.5, nx=6, ny=2, nz=4, x_min=3.0, y_min=-0.5, z_min=2.0)
    volume = torch.rand(1, 2, *right.shape)
    collapsed = collapse_perspective(volume, right, CAMERA, IDENTITY, (24, 32), torch.linspace(1.0, 5.0, 30))
    assert not collapsed.valid[..., :16].any()  # u < 15.5 means x < 0
    assert collapsed.valid[0, 0, 11, 31]  # u = 31: x / z = 0.97, crosses the grid at z ~ 3.1 .. 4 (y ~ 0)


def test_columns_in_view_is_the_union_of_the_cameras_frustums_in_bev_order() -> None:
    narrow = intrinsics_matrix(32.0, 32.0, 15.5, 11.5)  # 32 x 24 image: seen where |x| <= z / 2, |y| <= 3 z / 8
    cameras = torch.cat([IDENTITY, translation(-1.0, 0.0, 0.0)])[None]  # [1, 2, 4, 4]; camera 1 sits at x = +1
    seen = columns_in_view(SPEC, narrow.expand(1, 2, 3, 3), cameras, (24, 32))
    centres = SPEC.centres()[0]  # [Z, X, 3]; every column has a centre at y = -0.25, inside |y| <= 3 z / 8
    x, z = centres[..., 0], centres[..., 2]
    expected = ((x.abs() <= z / 2) | ((x - 1).abs() <= z / 2)).flip(0)  # row 0 = farthest
    assert seen.shape == (1, 8, 6)
    assert torch.equal(seen[0], expected)
    assert not seen[0, -1, 0] and seen[0, 0, 0]  # near left column unseen, far left seen
    only_first = columns_in_view(SPEC, narrow[None, None], IDENTITY[None], (24, 32))
    assert torch.equal(only_first[0], (x.abs() <= z / 2).flip(0))


@pytest.mark.parametrize("batch", [1, 2])
def test_ray_sums_equal_trilinear_grid_samples_summed_along_each_ray_with_their_gradient(batch: int) -> None:
    """The embedding-bag collapse against grid_sample: points inside, on the border and outside the grid, and a
    ray that never meets it (its samples are left out of the bags); batch 1 too (its table is a strided view)."""
    generator = torch.Generator().manual_seed(0)
    volume = torch.randn(batch, 3, SPEC.ny, SPEC.nz, SPEC.nx, generator=generator, requires_grad=True)
    low = torch.tensor([SPEC.x_min, SPEC.y_min, SPEC.z_min]) - 1.0
    high = torch.tensor([SPEC.x_max, SPEC.y_max, SPEC.z_max]) + 1.0
    points = low + (high - low) * torch.rand(batch, 5, 7, 3, generator=generator)  # 5 rays of 7 samples
    points[:, 1, :, 2] = SPEC.z_max + 0.5  # every sample of ray 1 beyond the grid
    sums = _ray_sums(volume, SPEC, points)
    reference = _sample_grid(volume, SPEC, points.reshape(batch, -1, 3)).values.reshape(batch, 3, 5, 7).sum(-1)
    assert torch.equal(sums[:, :, 1], torch.zeros(batch, 3))
    torch.testing.assert_close(sums, reference, rtol=1e-5, atol=1e-6)
    (grad,) = torch.autograd.grad((sums**2).sum(), volume)
    (expected,) = torch.autograd.grad((reference**2).sum(), volume)
    torch.testing.assert_close(grad, expected, rtol=1e-5, atol=1e-5)


def test_ray_termination_puts_the_weight_on_the_first_wall_and_follows_beer_lambert_in_fog() -> None:
    grid = VoxelGridSpec(voxel_size=1.0, nx=8, ny=4, nz=12, x_min=-4.0, y_min=-2.0, z_min=0.0)
    wall = torch.zeros(1, 1, *grid.shape)
    wall[:, :, :, 6] = 20.0  # z 6-7 m, and a second one behind it
    wall[:, :, :, 9] = 20.0
    ahead = ray_termination(wall, grid)[0, 0, :, :, 3:5].mean(dim=(0, 2))  # the columns straight ahead, per z
    torch.testing.assert_close(ahead, torch.eye(12)[6], atol=1e-4, rtol=0)  # nothing in front, nothing behind
    fog = torch.full((2, 1, *grid.shape), 0.1)
    distance = grid.centres().norm(dim=-1)  # [Y, Z, X]
    expected = torch.exp(-0.1 * (distance - 0.5)) * (1 - torch.exp(torch.tensor(-0.1)))  # T to the near face
    torch.testing.assert_close(ray_termination(fog, grid)[1, 0], expected, atol=1e-5, rtol=1e-4)
    assert ray_termination(torch.zeros_like(fog), grid).eq(0).all()
