"""Pixel sampling with pixel centres at integers and align_corners=False."""

import torch
import torch.nn.functional as F

from letsmap.geometry import grid_sample_float32, in_image, pixels_to_grid, sample_pixels
from letsmap.geometry.sampling import gather_sample


def test_pixels_to_grid_puts_centres_inside_and_edges_at_minus_one_and_one() -> None:
    uv = torch.tensor([[0.0, 0.0], [3.0, 1.0], [-0.5, -0.5], [3.5, 1.5]])
    grid = pixels_to_grid(uv, height=2, width=4)
    expected = torch.tensor([[-0.75, -0.5], [0.75, 0.5], [-1.0, -1.0], [1.0, 1.0]])
    torch.testing.assert_close(grid, expected)


def test_in_image_uses_the_pixel_extent() -> None:
    uv = torch.tensor([[-0.5, 0.0], [-0.51, 0.0], [3.5, 1.5], [3.5, 1.51]])
    assert in_image(uv, height=2, width=4).tolist() == [True, False, True, False]


def test_sample_pixels_exact_at_centres_bilinear_between_and_masks_outside() -> None:
    image = torch.arange(12.0).reshape(1, 1, 3, 4)  # value = 4 v + u
    uv = torch.tensor([[[2.0, 1.0], [1.5, 0.5], [0.25, 2.0], [5.0, 1.0]]])  # [1, 4, 2]
    sampled = sample_pixels(image, uv)
    assert sampled.values.shape == (1, 1, 4) and sampled.valid.shape == (1, 1, 4)
    torch.testing.assert_close(sampled.values[0, 0, :3], torch.tensor([6.0, 3.5, 8.25]))
    assert sampled.valid[0, 0].tolist() == [True, True, True, False]


def test_sample_pixels_keeps_extra_sample_dims() -> None:
    image = torch.rand(2, 3, 5, 6)
    uv = torch.zeros(2, 4, 7, 2)
    sampled = sample_pixels(image, uv)
    assert sampled.values.shape == (2, 3, 4, 7) and sampled.valid.shape == (2, 1, 4, 7)
    torch.testing.assert_close(sampled.values[:, :, 1, 2], image[:, :, 0, 0])


def test_grid_sample_float32_addresses_wide_bfloat16_images_exactly() -> None:
    image = torch.rand(1, 1, 1, 1000).to(torch.bfloat16)
    grid = pixels_to_grid(torch.tensor([[[[997.0, 0.0]]]]), height=1, width=1000)  # [1, 1, 1, 2]
    sampled = grid_sample_float32(image, grid)
    assert sampled.dtype == torch.bfloat16
    assert sampled[0, 0, 0, 0] == image[0, 0, 0, 997]


def test_gather_sample_equals_grid_sample_inside_outside_and_on_the_edges() -> None:
    generator = torch.Generator().manual_seed(0)
    image = torch.rand(2, 3, 5, 7, generator=generator)
    grid = torch.rand(2, 4, 9, 2, generator=generator) * 2.6 - 1.3  # beyond the image on every side
    grid[0, 0, :3] = torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 1.0]])  # the extent's corners and edge
    for mode in ("bilinear", "nearest"):
        for padding in ("zeros", "border"):
            expected = F.grid_sample(image, grid, mode=mode, padding_mode=padding, align_corners=False)
            torch.testing.assert_close(gather_sample(image, grid, mode, padding), expected, atol=1e-6, rtol=1e-6)
