"""Adapters, field, liftings and heads against properties that can be checked exactly."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from letsmap.builtins.adapters.bifpn import BiFPNConfig, build_bifpn
from letsmap.builtins.adapters.masked_conv import MaskedConvConfig, build_masked_conv
from letsmap.builtins.fields.density import DensityFieldConfig, build_density_field, sinusoidal_encoding
from letsmap.builtins.heads.bev import BevHeadConfig, build_bev_head
from letsmap.builtins.heads.rgb import RgbHeadConfig, build_rgb_head
from letsmap.builtins.lifting.depth_distribution import DepthDistributionConfig, bin_weights, build_depth_distribution
from letsmap.builtins.lifting.uniform import UniformLiftingConfig, build_uniform
from letsmap.geometry.camera import intrinsics_matrix, project
from letsmap.geometry.sampling import pixels_to_grid, sample_pixels
from letsmap.geometry.voxels import VoxelGridSpec, ray_termination
from letsmap.parts import FeatureMap, FeatureSpec, HeadInputs, VoxelFeatures

SPEC = FeatureSpec(strides=(8, 16, 32), channels=(6, 10, 12))
GRID = VoxelGridSpec(voxel_size=1.0, nx=8, ny=4, nz=6, x_min=-4.0, y_min=-2.0, z_min=0.0)


def _features(batch: int = 2, height: int = 64, width: int = 96) -> list[torch.Tensor]:
    return [torch.randn(batch, c, height // s, width // s) for s, c in zip(SPEC.strides, SPEC.channels, strict=True)]


def test_bifpn_returns_the_finest_scale_and_normalised_fusion() -> None:
    adapter = build_bifpn(BiFPNConfig(width=8, repeats=2))(SPEC)
    out = adapter(_features())
    assert out.features.shape == (2, 8, 8, 12) and out.stride == 8 and out.visible is None
    node = adapter.layers[0].top_down[0]
    with torch.no_grad():
        node.weights.copy_(torch.tensor([3.0, -1.0]))  # relu -> [3, 0]: the second input must not count
    x = torch.randn(1, 8, 4, 4)
    expected = node.norm(node.pointwise(node.depthwise(torch.nn.functional.silu(x * 3 / (3 + node.eps)))))
    assert torch.allclose(node([x, torch.randn(1, 8, 4, 4)]), expected, atol=1e-6)


def test_masked_conv_never_reads_masked_positions_and_fills_them_with_the_token() -> None:
    adapter = build_masked_conv(MaskedConvConfig(width=8))(SPEC)
    adapter.train()
    features = _features(batch=1, height=64, width=128)
    mask = torch.zeros(1, 2, 4, dtype=torch.bool)  # granularity 32: 2 x 4 cells
    mask[0, 0, 1] = mask[0, 1, 3] = True
    out = adapter(features, mask)
    # perturb the inputs under the masked cells only: visible outputs must not move
    pixel_mask = mask.repeat_interleave(32, 1).repeat_interleave(32, 2)[:, None].float()
    perturbed = [
        f + 100 * torch.nn.functional.interpolate(pixel_mask, size=f.shape[-2:]) * torch.randn_like(f) for f in features
    ]
    again = adapter(perturbed, mask)
    visible = out.visible.expand_as(out.features)
    assert torch.allclose(out.features[visible], again.features[visible], atol=1e-5)
    token = adapter.mask_token.expand(1, 8, *out.features.shape[-2:])
    assert torch.equal(out.features[~visible], token[~visible])
    assert out.visible.float().mean().item() == 6 / 8


def test_field_is_zero_outside_the_view_and_chunking_does_not_change_it() -> None:
    k = intrinsics_matrix(32.0, 32.0, 31.5, 15.5).expand(1, 3, 3)
    features = FeatureMap(torch.randn(1, 8, 4, 8), stride=8)
    points = torch.tensor([[[0.0, 0.0, 5.0], [1.0, 0.5, 10.0], [0.0, 0.0, -5.0], [50.0, 0.0, 5.0]]])
    whole = build_density_field(DensityFieldConfig(hidden=16))(8)
    chunked = build_density_field(DensityFieldConfig(hidden=16, chunk_size=1))(8)
    chunked.load_state_dict(whole.state_dict())
    sigma = whole(features, points, k, (32, 64))
    assert sigma.shape == (1, 4) and (sigma[0, :2] > 0).all() and (sigma[0, 2:] == 0).all()
    assert torch.allclose(chunked(features, points, k, (32, 64)), sigma)


def test_field_is_the_mlp_of_sampled_features_and_code() -> None:
    """Projecting the features before sampling (the field's shortcut) equals MLP([f(u_x), gamma(u_x, d_x)])."""
    torch.manual_seed(0)
    k = intrinsics_matrix(32.0, 32.0, 31.5, 15.5).expand(2, 3, 3)
    features = FeatureMap(torch.randn(2, 8, 4, 8), stride=8)
    points = torch.randn(2, 50, 3) * torch.tensor([4.0, 2.0, 6.0]) + torch.tensor([0.0, 0.0, 8.0])
    field = build_density_field(DensityFieldConfig(hidden=16, near=1.0, far=40.0))(8)
    projection = project(points, k)
    sampled = sample_pixels(features.features, (projection.uv + 0.5) / 8 - 0.5)
    inside = sampled.valid[:, 0] & (projection.depth > 1e-3)
    code = sinusoidal_encoding(
        torch.cat([pixels_to_grid(projection.uv, 32, 64),
                   field._normalised_distance(points.norm(dim=-1))[..., None]], -1),
        field.frequencies,
        field.base_frequency,
    )
    expected = F.softplus(field.mlp(torch.cat([sampled.values.transpose(1, 2), code], -1)))[..., 0] * inside
    assert 20 < inside.sum() < 100  # some points fall outside the view or behind the camera
    torch.testing.assert_close(field(features, points, k, (32, 64)), expected, atol=1e-6, rtol=1e-5)


def test_field_initial_depth_sets_the_starting_density_and_log_code_spans_the_range() -> None:
    k = intrinsics_matrix(32.0, 32.0, 31.5, 15.5).expand(1, 3, 3)
    features = FeatureMap(torch.zeros(1, 8, 4, 8), stride=8)
    points = torch.tensor([[[0.0, 0.0, 2.0], [0.0, 0.0, 10.0], [0.0, 0.0, 30.0]]])
    field = build_density_field(DensityFieldConfig(hidden=16, initial_depth=20.0, frequencies=0))(8)
    sigma = field(features, points, k, (32, 64))
    assert torch.allclose(sigma, torch.full_like(sigma, 1 / 20.0), rtol=0.5), sigma  # ~1/20 m anywhere at first
    code = build_density_field(DensityFieldConfig(near=1.0, far=16.0, distance_code="log"))(8)
    normalised = code._normalised_distance(torch.tensor([1.0, 4.0, 16.0]))
    torch.testing.assert_close(normalised, torch.tensor([1.0, 0.0, -1.0]))


def test_uniform_lifting_is_the_projected_feature_times_density() -> None:
    k = intrinsics_matrix(8.0, 8.0, 7.5, 3.5).expand(1, 3, 3)  # 8 x 16 image, feature stride 1
    features = FeatureMap(torch.arange(16.0).expand(1, 1, 8, 16).clone(), stride=1)  # feature = column index
    density = torch.rand(1, 1, *GRID.shape)
    voxels = build_uniform(UniformLiftingConfig())(1)(features, k, (8, 16), GRID, density)
    centres = GRID.centres()  # [Y, Z, X, 3]
    column = 8.0 * centres[..., 0] / centres[..., 2] + 7.5  # u of each voxel centre
    valid = voxels.valid[0, 0]
    expected = column.clamp(0, 15) * density[0, 0]
    assert valid.any() and torch.allclose(voxels.features[0, 0][valid], expected[valid], atol=1e-4)
    occupancy = build_uniform(UniformLiftingConfig(weight="occupancy"))(1)(features, k, (8, 16), GRID, 50 * density)
    share = 1 - torch.exp(-50 * density[0, 0] * GRID.voxel_size)  # of a ray crossing the voxel, ending in it
    assert torch.allclose(occupancy.features[0, 0][valid], (column.clamp(0, 15) * share)[valid], atol=1e-4)
    assert occupancy.features.abs().max() <= 15 + 1e-4  # bounded by the feature: sigma 50 weighs as 1
    termination = build_uniform(UniformLiftingConfig(weight="termination"))(1)(features, k, (8, 16), GRID, density)
    ends = ray_termination(density, GRID)[0, 0]
    assert torch.allclose(termination.features[0, 0][valid], (column.clamp(0, 15) * ends)[valid], atol=1e-4)


@pytest.mark.parametrize("bins", [12, 4])  # 4: the first and last slices lie beyond the outer bin centres
def test_depth_distribution_with_flat_logits_equals_uniform_lifting(bins: int) -> None:
    weights = bin_weights(GRID, bins, torch.device("cpu"))
    assert torch.allclose(weights.sum(0), torch.ones(GRID.nz))  # every slice interpolates between bins
    k = intrinsics_matrix(8.0, 8.0, 7.5, 3.5).expand(1, 3, 3)
    features = FeatureMap(torch.randn(1, 3, 8, 16), stride=1)
    lifting = build_depth_distribution(DepthDistributionConfig(bins=bins))(3)
    with torch.no_grad():
        lifting.depth_logits.weight.zero_()
        lifting.depth_logits.bias.zero_()
    uniform = build_uniform(UniformLiftingConfig())(3)(features, k, (8, 16), GRID, None)
    categorical = lifting(features, k, (8, 16), GRID, None)
    assert torch.allclose(categorical.features, uniform.features, atol=1e-5)


def test_bev_head_rows_run_from_far_to_near() -> None:
    inputs = HeadInputs(channels=1, stride=8, grid=GRID)
    head = build_bev_head(BevHeadConfig(classes=1, hidden=1, layers=1, upsample=2))(inputs)
    volume = torch.zeros(1, 1, *GRID.shape)
    volume[:, :, :, -1] = 1.0  # the farthest forward slice
    collapsed = head._collapse(VoxelFeatures(volume, valid=torch.ones_like(volume, dtype=torch.bool)))
    assert collapsed.shape == (1, 1, GRID.nz, GRID.nx)
    assert collapsed[0, 0, 0].eq(1).all() and collapsed[0, 0, 1:].eq(0).all()
    logits = head(VoxelFeatures(volume, valid=torch.ones_like(volume, dtype=torch.bool))).logits
    assert logits.shape == (1, 1, 2 * GRID.nz, 2 * GRID.nx)
    for collapse in ("learned", "conv"):
        other = build_bev_head(BevHeadConfig(classes=3, collapse=collapse))(inputs)
        assert other(VoxelFeatures(volume, valid=volume > -1)).logits.shape == (1, 3, GRID.nz, GRID.nx)


def seen_extent(seen: torch.Tensor) -> tuple[int, int]:
    """Rows and columns spanned by the True cells of a ``[H, W]`` mask (the cells a gradient reached)."""
    rows, cols = seen.any(dim=1).nonzero().flatten(), seen.any(dim=0).nonzero().flatten()
    return int(rows.max() - rows.min() + 1), int(cols.max() - cols.min() + 1)


@pytest.mark.parametrize(("layers", "dilations", "cells"), [(2, [], 5), (6, [], 13), (6, [1, 2, 4, 8, 1, 1], 35)])
def test_bev_head_sees_the_cells_its_dilations_give(layers: int, dilations: list[int], cells: int) -> None:
    """Which BEV cells reach the centre output cell, measured by the gradient: 1 + 2 * sum(dilations)."""
    torch.manual_seed(0)
    grid = VoxelGridSpec(voxel_size=1.0, nx=41, ny=2, nz=41, x_min=-20.5, y_min=-1.0, z_min=0.0)
    head = build_bev_head(BevHeadConfig(classes=2, hidden=4, layers=layers, dilations=dilations))(
        HeadInputs(channels=2, stride=8, grid=grid)
    ).eval()  # batch norm of its running statistics: one cell's output depends on its neighbours alone
    volume = torch.randn(1, 2, *grid.shape, requires_grad=True)
    head(VoxelFeatures(volume, valid=torch.ones_like(volume, dtype=torch.bool))).logits[0, :, 20, 20].sum().backward()
    assert seen_extent(volume.grad.abs().sum(dim=(0, 1, 2)) > 0) == (cells, cells)  # over [Z, X]


@pytest.mark.parametrize(("layers", "dilations"), [(2, [1, 2, 4]), (2, [1, 0])])
def test_bev_head_refuses_dilations_that_do_not_match_its_layers(layers: int, dilations: list[int]) -> None:
    with pytest.raises(ValueError, match="dilations"):
        BevHeadConfig(layers=layers, dilations=dilations)


def test_bev_head_density_profile_hands_each_height_cell_of_a_column_to_its_bev_cell() -> None:
    """A dense voxel at one height of the farthest slice reaches channel F + that height at row 0, and only there."""
    head = build_bev_head(BevHeadConfig(classes=1, density_profile=True))(
        HeadInputs(channels=3, stride=8, grid=GRID, density=True)
    )
    features, valid = torch.randn(1, 3, *GRID.shape), torch.ones(1, 1, *GRID.shape, dtype=torch.bool)
    density = torch.zeros(1, 1, *GRID.shape)
    density[0, 0, 2, -1, 5] = math.e - 1  # height cell 2, the farthest slice, column 5: log(1 + sigma) = 1
    profile = head._density_profile(VoxelFeatures(features, valid=valid, density=density))
    assert profile.shape == (1, GRID.ny, GRID.nz, GRID.nx)
    assert torch.isclose(profile[0, 2, 0, 5], torch.tensor(1.0)) and profile.sum() == pytest.approx(1.0)
    off = density.clone()
    off[0, 0, 2, -1, 5] = 0
    assert not torch.equal(head(VoxelFeatures(features, valid, density)).logits,
                           head(VoxelFeatures(features, valid, off)).logits)  # the 2D layers read it
    plain = build_bev_head(BevHeadConfig(classes=1))(HeadInputs(channels=3, stride=8, grid=GRID, density=True))
    assert plain.layers[0].in_channels == 3 and head.layers[0].in_channels == 3 + GRID.ny


def test_bev_head_density_profile_is_refused_without_a_density() -> None:
    config = BevHeadConfig(density_profile=True)
    with pytest.raises(ValueError, match="density_profile: the model has no geometric pathway"):
        build_bev_head(config)(HeadInputs(channels=3, stride=8, grid=GRID))
    head = build_bev_head(config)(HeadInputs(channels=3, stride=8, grid=GRID, density=True))
    volume = torch.randn(1, 3, *GRID.shape)
    with pytest.raises(ValueError, match="the lifting passes no density"):  # dense_transformer's voxels carry none
        head(VoxelFeatures(volume, valid=volume > -10))


@pytest.mark.parametrize(("dilations", "cells"), [("two_conv", 5), ("few_patches", 21), ([2, 3], 11)])
def test_rgb_head_sees_the_receptive_field_its_dilations_give(dilations: object, cells: int) -> None:
    """Which feature cells reach the centre output cell: measured by the gradient, 1 + 2 * sum(dilations)."""
    torch.manual_seed(0)
    config = RgbHeadConfig(hidden=4, dilations=dilations)
    head = build_rgb_head(config)(HeadInputs(channels=2, stride=2, grid=GRID))
    features = torch.randn(1, 2, 31, 31, requires_grad=True)
    head(features, (62, 62))[0, :, 30:32, 30:32].sum().backward()  # the output pixels of cell (15, 15)
    assert config.receptive_field() == cells
    assert seen_extent(features.grad.abs().sum(dim=(0, 1)) > 0) == (cells, cells)  # over [31, 31]


def test_rgb_head_returns_full_resolution_pixels() -> None:
    head = build_rgb_head(RgbHeadConfig(hidden=8))(HeadInputs(channels=4, stride=8, grid=GRID))
    assert head(torch.randn(2, 4, 5, 7), (40, 56)).shape == (2, 3, 40, 56)
