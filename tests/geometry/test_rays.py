"""Ray directions, patch sampling and sample distances against hand-solved values."""

import math

import torch

from letsmap.geometry import (
    distance_to_depth,
    intrinsics_matrix,
    ray_directions,
    ray_points,
    sample_along_rays,
    sample_patches,
)


def test_ray_directions_are_unit_and_hit_the_right_pixels() -> None:
    camera = intrinsics_matrix(100.0, 100.0, 50.0, 40.0)
    uv = torch.tensor([[50.0, 40.0], [150.0, 40.0], [50.0, -60.0]])
    directions = ray_directions(uv, camera)
    half = 1 / math.sqrt(2)
    expected = torch.tensor([[0.0, 0.0, 1.0], [half, 0.0, half], [0.0, -half, half]])
    torch.testing.assert_close(directions, expected)


def test_distance_to_depth_scales_by_the_forward_component() -> None:
    directions = torch.tensor([[0.6, 0.0, 0.8]])
    torch.testing.assert_close(distance_to_depth(torch.tensor([5.0]), directions), torch.tensor([4.0]))


def test_sample_patches_are_contiguous_in_bounds_and_seeded() -> None:
    uv = sample_patches(2, 20, 30, num_patches=5, patch_size=4, generator=torch.Generator().manual_seed(3))
    assert uv.shape == (2, 5 * 16, 2)
    again = sample_patches(2, 20, 30, num_patches=5, patch_size=4, generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(uv, again)
    patches = uv.reshape(2, 5, 4, 4, 2)
    offsets = patches - patches[:, :, :1, :1]  # relative to each patch's top-left pixel
    expected_u = torch.arange(4.0).expand(4, 4)
    torch.testing.assert_close(offsets[..., 0], expected_u.expand(2, 5, 4, 4))
    torch.testing.assert_close(offsets[..., 1], expected_u.T.expand(2, 5, 4, 4))
    assert uv[..., 0].min() >= 0 and uv[..., 0].max() <= 29 and uv[..., 1].max() <= 19


def test_sample_along_rays_bin_centres_linear_in_depth_and_disparity() -> None:
    depth = sample_along_rays(2.0, 10.0, 4, spacing="depth", stratified=False)
    torch.testing.assert_close(depth, torch.tensor([3.0, 5.0, 7.0, 9.0]))
    disparity = sample_along_rays(1.0, 4.0, 3, spacing="disparity", stratified=False)
    # disparity from 1 to 0.25 in 3 bins of 0.25: centres 0.875, 0.625, 0.375
    torch.testing.assert_close(disparity, 1 / torch.tensor([0.875, 0.625, 0.375]))


def test_log_spacing_gives_every_bin_the_same_ratio() -> None:
    # 1 to 16 m in 4 bins: edges 1, 2, 4, 8, 16; centres at the geometric middle of each bin
    log = sample_along_rays(1.0, 16.0, 4, spacing="log", stratified=False)
    torch.testing.assert_close(log, torch.tensor([2**0.5, 2**1.5, 2**2.5, 2**3.5]))


def test_stratified_samples_stay_in_their_bins_and_ascend() -> None:
    generator = torch.Generator().manual_seed(0)
    samples = sample_along_rays(3.0, 80.0, 64, shape=(7, 11), spacing="disparity", generator=generator)
    assert samples.shape == (7, 11, 64)
    assert (samples.diff(dim=-1) > 0).all() and samples.min() >= 3.0 and samples.max() <= 80.0
    edges = 1 / (1 / 3.0 + (1 / 80.0 - 1 / 3.0) * torch.arange(65.0) / 64)  # ascending distances
    assert ((samples >= edges[:-1] - 1e-4) & (samples <= edges[1:] + 1e-4)).all()


def test_ray_points_with_and_without_origins() -> None:
    directions = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # [2, 3]
    distances = torch.tensor([[1.0, 2.0], [3.0, 4.0]])  # [2, 2]
    points = ray_points(directions, distances)
    assert points.shape == (2, 2, 3)
    torch.testing.assert_close(points[1, 1], torch.tensor([4.0, 0.0, 0.0]))
    shifted = ray_points(directions, distances, origins=torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    torch.testing.assert_close(shifted[0, 0], torch.tensor([0.0, 1.0, 1.0]))
