"""Volume rendering: step densities, empty rays and a hand-composited two-sample ray."""

import math

import torch

from letsmap.geometry import expected_depth, expected_values, opacity, render_samples, render_weights, sample_along_rays


def test_step_density_renders_its_depth_within_one_sample_interval() -> None:
    distances = sample_along_rays(
        1.0, 20.0, 64, shape=(5,), spacing="depth", generator=torch.Generator().manual_seed(0)
    )
    surface = torch.tensor([2.5, 6.0, 9.3, 14.2, 18.0])[:, None]  # [5, 1]
    sigma = torch.where(distances >= surface, 1e3, 0.0)
    weights = render_weights(sigma, distances)
    first_inside = (distances >= surface).float().argmax(dim=-1, keepdim=True)  # [5, 1]
    interval = (distances.gather(-1, first_inside) - distances.gather(-1, first_inside - 1))[:, 0]
    assert ((expected_depth(weights, distances) - surface[:, 0]).abs() <= interval).all()
    torch.testing.assert_close(opacity(weights), torch.ones(5))


def test_empty_ray_has_zero_opacity_depth_and_features() -> None:
    distances = sample_along_rays(3.0, 80.0, 16, stratified=False)
    weights = render_weights(torch.zeros(16), distances)
    assert opacity(weights) == 0 and expected_depth(weights, distances) == 0
    torch.testing.assert_close(expected_values(weights, torch.rand(16, 3)), torch.zeros(3))


def test_two_sample_ray_hand_composite() -> None:
    distances = torch.tensor([1.0, 3.0])  # delta_0 = 2, last delta = 1e10
    sigma = torch.tensor([math.log(2) / 2, 1.0])  # alpha_0 = 1 - exp(-ln 2) = 0.5, alpha_1 = 1
    weights = render_weights(sigma, distances)
    torch.testing.assert_close(weights, torch.tensor([0.5, 0.5]))
    torch.testing.assert_close(expected_depth(weights, distances), torch.tensor(2.0))
    colours = torch.tensor([[1.0, 0.0], [0.0, 4.0]])
    torch.testing.assert_close(expected_values(weights, colours), torch.tensor([0.5, 2.0]))


def test_weights_match_the_cumulative_product_form() -> None:
    generator = torch.Generator().manual_seed(1)
    distances = sample_along_rays(1.0, 10.0, 32, shape=(4, 3), generator=generator)
    sigma = torch.rand(4, 3, 32, generator=generator)
    deltas = torch.cat([distances.diff(dim=-1), torch.full((4, 3, 1), 1e10)], dim=-1)
    alpha = 1 - torch.exp(-sigma * deltas)
    transmittance = torch.cumprod(torch.cat([torch.ones(4, 3, 1), 1 - alpha[..., :-1]], dim=-1), dim=-1)
    torch.testing.assert_close(render_weights(sigma, distances), transmittance * alpha)


def test_rendered_rays_find_a_wall_at_the_sample_it_starts_on_through_every_pixel() -> None:
    """A wall at camera-frame z >= 4.8 m, samples every 1 m of ray distance from 1 to 9 m (bin centres, chunks of 3):
    the ray through the principal point stops at its first sample past the wall, distance 5 (depth 5); the
    oblique ray along (3, 0, 4) / 5 at distance 6 (z = 4.8, depth 4.8)."""
    intrinsics = torch.tensor([[[4.0, 0.0, 2.0], [0.0, 4.0, 2.0], [0.0, 0.0, 1.0]]])
    uv = torch.tensor([[[2.0, 2.0], [5.0, 2.0], [2.0, 2.0], [5.0, 2.0]]])  # u = 5: x / z = 3 / 4, (3, 0, 4) / 5

    def wall(directions: torch.Tensor, distances: torch.Tensor) -> torch.Tensor:
        return torch.where(directions[..., None, 2] * distances >= 4.8 - 1e-4, 1e4, 0.0)

    depths, weights = render_samples(wall, uv, intrinsics, 0.5, 9.5, 9, "depth", stratified=False, chunk_size=3)
    depth, alpha = expected_depth(weights, depths), opacity(weights)
    torch.testing.assert_close(depth, torch.tensor([[5.0, 4.8, 5.0, 4.8]]))
    torch.testing.assert_close(alpha, torch.ones(1, 4))
