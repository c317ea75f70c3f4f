"""Inverse and forward warping of a textured fronto-parallel plane rendered analytically."""

import math

import torch

from letsmap.geometry import (
    axis_angle_to_rotation,
    composite_warp,
    forward_warp,
    intrinsics_matrix,
    inverse_warp,
    invert_pose,
    make_pose,
    pixel_grid,
    relative_pose,
)

HEIGHT, WIDTH, PLANE_Z = 48, 64, 8.0
INTRINSICS = intrinsics_matrix(60.0, 60.0, 31.5, 23.5).to(torch.float64)


def texture(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Smooth intensity in [0.05, 0.95] on the plane (periods of 8+ pixels at this depth)."""
    return 0.5 + 0.25 * torch.sin(2 * math.pi * x / 1.3) * torch.cos(2 * math.pi * y / 1.7) + 0.2 * torch.sin(x + y)


def render_plane(cam_to_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact image and camera-frame depth ``[1, 1, H, W]`` of the world plane z = PLANE_Z."""
    uv = pixel_grid(HEIGHT, WIDTH, dtype=torch.float64).reshape(-1, 2)
    rays = torch.cat([uv, torch.ones_like(uv[:, :1])], -1) @ torch.linalg.inv(INTRINSICS).T  # camera z = 1
    rotation, centre = cam_to_world[:3, :3], cam_to_world[:3, 3]
    world_rays = rays @ rotation.T
    depth = (PLANE_Z - centre[2]) / world_rays[:, 2]  # camera z of the hit, since rays have z = 1
    hits = centre + world_rays * depth[:, None]
    image = texture(hits[:, 0], hits[:, 1])
    return image.reshape(1, 1, HEIGHT, WIDTH).float(), depth.reshape(1, 1, HEIGHT, WIDTH).float()


POSE_A = make_pose(torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
POSE_B = make_pose(
    axis_angle_to_rotation(torch.tensor([0.0, 0.03, 0.0], dtype=torch.float64)),
    torch.tensor([0.4, -0.2, 0.5], dtype=torch.float64),
)
K = INTRINSICS.float()[None]


def mean_error(warped: torch.Tensor, valid: torch.Tensor, truth: torch.Tensor) -> float:
    assert valid.float().mean() > 0.7  # most of the view overlaps
    return (warped - truth).abs()[valid].mean().item()


def test_inverse_warp_reproduces_the_target_and_wrong_depth_does_not() -> None:
    image_a, depth_a = render_plane(POSE_A)
    image_b, _ = render_plane(POSE_B)
    a_to_b = relative_pose(POSE_A, POSE_B)[None]
    good = inverse_warp(image_b, depth_a, K, K, a_to_b)
    bad = inverse_warp(image_b, depth_a * 1.2, K, K, a_to_b)
    good_error = mean_error(good.values, good.valid, image_a)
    assert good_error < 0.01  # 1% of the [0, 1] intensity range
    assert mean_error(bad.values, bad.valid, image_a) > 5 * good_error


def test_forward_warp_reproduces_the_target_and_wrong_depth_does_not() -> None:
    image_a, depth_a = render_plane(POSE_A)
    image_b, _ = render_plane(POSE_B)
    a_to_b = relative_pose(POSE_A, POSE_B)[None]
    good = forward_warp(image_a, depth_a, K, K, a_to_b, (HEIGHT, WIDTH))
    bad = forward_warp(image_a, depth_a * 1.2, K, K, a_to_b, (HEIGHT, WIDTH))
    good_error = mean_error(good.values, good.valid, image_b)
    assert good_error < 0.01
    assert mean_error(bad.values, bad.valid, image_b) > 5 * good_error


def test_identity_warps_are_exact_and_fully_valid() -> None:
    image = torch.rand(2, 3, 6, 7)
    depth = torch.rand(2, 1, 6, 7) + 1.0
    camera = intrinsics_matrix(5.0, 5.0, 3.0, 2.5).expand(2, 3, 3)
    identity = torch.eye(4).expand(2, 4, 4)
    for warped in (
        inverse_warp(image, depth, camera, camera, identity),
        forward_warp(image, depth, camera, camera, identity, (6, 7)),
    ):
        torch.testing.assert_close(warped.values, image)
        assert warped.valid.all()


def test_forward_warp_nearest_surface_wins() -> None:
    # background at z = 10 (colour 0) with a near square at z = 2 (colour 1) in the source view
    camera = intrinsics_matrix(20.0, 20.0, 15.5, 15.5)[None]
    depth = torch.full((1, 1, 32, 32), 10.0)
    depth[..., 12:20, 12:20] = 2.0
    image = (depth < 5).float()
    # the target camera sits 0.5 m to the left: the near square shifts 20 * 0.5 / 2 = 5 px right,
    # the background 1 px right, so background pixels land under the square as well
    source_to_target = invert_pose(make_pose(torch.eye(3), torch.tensor([-0.5, 0.0, 0.0])))[None]
    warped = forward_warp(image, depth, camera, camera, source_to_target, (32, 32))
    square = warped.values[0, 0, 13:19, 18:24]
    torch.testing.assert_close(square, torch.ones_like(square), atol=1e-3, rtol=0)
    left_of_square = warped.values[0, 0, 13:19, 12:16]  # uncovered background (shifted by 1 px)
    torch.testing.assert_close(left_of_square, torch.zeros_like(left_of_square), atol=1e-3, rtol=0)


def test_warps_pass_gradients_to_the_depth() -> None:
    image_a, depth_a = render_plane(POSE_A)
    image_b, _ = render_plane(POSE_B)
    a_to_b = relative_pose(POSE_A, POSE_B)[None]
    for warp in ("inverse", "forward"):
        depth = (depth_a * 1.1).requires_grad_(True)
        if warp == "inverse":
            warped, truth = inverse_warp(image_b, depth, K, K, a_to_b), image_a
        else:
            warped, truth = forward_warp(image_a, depth, K, K, a_to_b, (HEIGHT, WIDTH)), image_b
        (warped.values - truth).abs()[warped.valid].mean().backward()
        assert torch.isfinite(depth.grad).all() and depth.grad.abs().sum() > 0


def test_warps_keep_pixel_geometry_exact_for_bfloat16_inputs() -> None:
    # bfloat16 cannot represent pixel index 257; geometry must still be computed in float32
    width = 300
    image = torch.rand(1, 1, 4, width, generator=torch.Generator().manual_seed(0)).to(torch.bfloat16)
    depth = torch.full((1, 1, 4, width), 5.0, dtype=torch.bfloat16)
    camera = intrinsics_matrix(100.0, 100.0, width / 2 - 0.5, 1.5)[None]
    identity = torch.eye(4)[None]
    for warped in (
        inverse_warp(image, depth, camera, camera, identity),
        forward_warp(image, depth, camera, camera, identity, (4, width)),
    ):
        assert warped.values.dtype == torch.bfloat16
        # float32 round-off may move a value by one bfloat16 step; a bfloat16 grid is off by pixels
        torch.testing.assert_close(warped.values, image, atol=1e-2, rtol=0)


def test_forward_warp_of_a_view_that_misses_the_target_is_empty_and_finite() -> None:
    image_a, depth_a = render_plane(POSE_A)
    depth = depth_a.clone().requires_grad_(True)
    behind = make_pose(torch.eye(3), torch.tensor([0.0, 0.0, -20.0]))[None]  # the plane ends up behind the target
    warped = forward_warp(image_a, depth, K, K, behind, (HEIGHT, WIDTH))
    assert not warped.valid.any() and (warped.values == 0).all()
    warped.values.sum().backward()
    assert torch.isfinite(depth.grad).all()


def test_forward_warp_valid_where_the_weight_reaches_min_weight() -> None:
    # one source pixel lands at (0.5, 0.5) of a 2 x 2 target: each target pixel gets exactly 0.25
    colour = torch.tensor([0.2, 0.4, 0.6]).reshape(1, 3, 1, 1)
    depth = torch.full((1, 1, 1, 1), 5.0)
    source_k = intrinsics_matrix(1.0, 1.0, 0.0, 0.0)[None]
    target_k = intrinsics_matrix(1.0, 1.0, 0.5, 0.5)[None]
    identity = torch.eye(4)[None]
    reached = forward_warp(colour, depth, source_k, target_k, identity, (2, 2), min_weight=0.25)
    assert reached.valid.all()  # "at least min_weight" (docs/geometry.md section 4)
    torch.testing.assert_close(reached.values, colour.expand(1, 3, 2, 2))
    short = forward_warp(colour, depth, source_k, target_k, identity, (2, 2), min_weight=0.26)
    assert not short.valid.any()


def rays_of(depth: torch.Tensor, offsets: list[float], weights: list[float]) -> tuple:
    """Every pixel's ray with samples at ``depth * offsets`` carrying ``weights``: uv ``[1, HW, 2]``, ``[1, HW, S]``."""
    uv = pixel_grid(HEIGHT, WIDTH).reshape(1, -1, 2)
    flat = depth.reshape(1, -1, 1)
    samples = flat * torch.tensor(offsets)  # [1, HW, S]
    return uv, samples, torch.tensor(weights).expand_as(samples).contiguous()


def test_composite_warp_with_every_weight_on_the_surface_is_the_inverse_warp() -> None:
    image_a, depth_a = render_plane(POSE_A)
    image_b, _ = render_plane(POSE_B)
    a_to_b = relative_pose(POSE_A, POSE_B)[None]
    uv, samples, weights = rays_of(depth_a, [0.5, 1.0, 2.0], [0.0, 1.0, 0.0])
    along = composite_warp(image_b, uv, samples, weights, K, K, a_to_b)
    warped = inverse_warp(image_b, depth_a, K, K, a_to_b)
    valid = warped.valid.reshape(1, 1, -1)
    torch.testing.assert_close(along.values[valid.expand_as(along.values)],
                               warped.values.reshape(1, 1, -1)[valid.expand_as(along.values)])
    assert torch.equal(along.valid, valid)


def test_composite_warp_penalises_weight_spread_that_the_expected_depth_hides() -> None:
    """Weights split around the surface give its depth as their mean, so a warp from the expected depth cannot
    tell them from a sharp surface; compositing blends the colours of both depths and can."""
    image_a, depth_a = render_plane(POSE_A)
    image_b, _ = render_plane(POSE_B)
    a_to_b = relative_pose(POSE_A, POSE_B)[None]
    sharp = composite_warp(image_b, *rays_of(depth_a, [0.7, 1.0, 1.3], [0.0, 1.0, 0.0]), K, K, a_to_b)
    spread = composite_warp(image_b, *rays_of(depth_a, [0.7, 1.0, 1.3], [0.5, 0.0, 0.5]), K, K, a_to_b)
    valid = sharp.valid & spread.valid
    truth = image_a.reshape(1, 1, -1)
    sharp_error = (sharp.values - truth).abs()[valid].mean().item()
    assert sharp_error < 0.01
    assert (spread.values - truth).abs()[valid].mean().item() > 5 * sharp_error


def test_composite_warp_drops_rays_whose_weight_lies_mostly_out_of_view() -> None:
    image = torch.rand(1, 3, HEIGHT, WIDTH, generator=torch.Generator().manual_seed(0))
    depth = torch.full((1, 1, HEIGHT, WIDTH), 5.0)
    identity = torch.eye(4)[None]
    held = composite_warp(image, *rays_of(depth, [1.0, -1.0], [0.6, 0.4]), K, K, identity)  # behind the camera
    lost = composite_warp(image, *rays_of(depth, [1.0, -1.0], [0.4, 0.6]), K, K, identity)
    assert held.valid.all() and not lost.valid.any()
    # renormalised in view (without it, 0.6 of the colour); bilinear sampling at pixel centres projected in float32
    # lands ~1e-5 px off them, which a step of up to 1 between random neighbours turns into ~1e-5 of colour
    torch.testing.assert_close(held.values, image.reshape(1, 3, -1), atol=1e-4, rtol=0)
