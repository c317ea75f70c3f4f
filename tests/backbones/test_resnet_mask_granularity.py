"""ResNet's ``mask_granularity``: cells finer than C5 are accepted and hide exactly their pixels."""

from __future__ import annotations

import pytest
import torch

from letsmap.plugin_manager import load_plugins

REGISTRY = load_plugins(autoload=False).registry


@pytest.mark.parametrize("granularity", [8, 16])
def test_a_finer_mask_cell_hides_its_pixels_and_nothing_else(granularity: int) -> None:
    spec = REGISTRY.spec("backbone", "resnet")
    backbone = REGISTRY.build("backbone", spec.config(variant="tiny", mask_granularity=granularity)).eval()
    assert backbone.mask_granularity == granularity and backbone.input_multiple == 32
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(1, 3, 32, 64, generator=generator)
    mask = torch.zeros(1, 32 // granularity, 64 // granularity, dtype=torch.bool)
    mask[0, 0, 1] = True  # one cell: rows [0, g), columns [g, 2g)
    changed_inside, changed_outside = images.clone(), images.clone()
    changed_inside[..., :granularity, granularity : 2 * granularity] = 0.5
    changed_outside[..., :granularity, :granularity] = 0.5
    with torch.no_grad():
        masked = backbone(images, mask)
        inside = backbone(changed_inside, mask)
        outside = backbone(changed_outside, mask)
    assert all(torch.equal(a, b) for a, b in zip(masked, inside, strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(masked, outside, strict=True))
    with pytest.raises(ValueError, match=f"H/{granularity}"):
        backbone(images, torch.zeros(1, 1, 2, dtype=torch.bool))  # a C5-sized mask is the wrong grid now


def test_mask_granularity_outside_the_listed_values_is_refused() -> None:
    with pytest.raises(ValueError, match="mask_granularity"):
        REGISTRY.spec("backbone", "resnet").config(variant="tiny", mask_granularity=4)
