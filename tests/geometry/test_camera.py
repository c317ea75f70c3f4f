"""Pinhole cameras against OpenCV's projectPoints and hand-computed intrinsics."""

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from letsmap.geometry import (
    Projection,
    axis_angle_to_rotation,
    backproject,
    crop_intrinsics,
    intrinsics_matrix,
    make_pose,
    pixel_grid,
    project,
    resize_intrinsics,
    transform_points,
)


def test_intrinsics_matrix_layout_and_broadcast() -> None:
    matrix = intrinsics_matrix(torch.tensor([100.0, 200.0]), 150.0, 31.5, 23.5)
    assert matrix.shape == (2, 3, 3)
    torch.testing.assert_close(matrix[1], torch.tensor([[200.0, 0, 31.5], [0, 150.0, 23.5], [0, 0, 1]]))


def test_projection_matches_opencv_on_random_cameras_and_points() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        fx, fy = rng.uniform(100, 800, size=2)
        cx, cy = rng.uniform(100, 600, size=2)
        rvec, tvec = rng.normal(scale=0.3, size=3), rng.normal(size=3)
        world = rng.normal(size=(50, 3)) + np.array([0.0, 0.0, 12.0])  # in front after the small motion
        camera = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        expected, _ = cv2.projectPoints(world, rvec, tvec, camera, None)
        world_to_camera = make_pose(axis_angle_to_rotation(torch.from_numpy(rvec)), torch.from_numpy(tvec))
        points = transform_points(world_to_camera, torch.from_numpy(world))
        projection = project(points, torch.from_numpy(camera))
        assert isinstance(projection, Projection)
        np.testing.assert_allclose(projection.uv.numpy(), expected[:, 0], rtol=1e-9, atol=1e-7)
        assert (projection.depth > 0).all()
        round_trip = backproject(projection.uv, projection.depth, torch.from_numpy(camera))
        np.testing.assert_allclose(round_trip.numpy(), points.numpy(), atol=1e-9)


def test_backproject_hand_case() -> None:
    camera = intrinsics_matrix(100.0, 50.0, 20.0, 10.0)
    point = backproject(torch.tensor([[120.0, 60.0]]), torch.tensor([2.0]), camera)
    torch.testing.assert_close(point, torch.tensor([[2.0, 2.0, 2.0]]))  # ((120-20)/100, (60-10)/50, 1) * 2


def test_project_flags_points_behind_the_camera_by_depth() -> None:
    projection = project(torch.tensor([[0.0, 0.0, -1.0], [1.0, 1.0, 2.0]]), intrinsics_matrix(10.0, 10.0, 5.0, 5.0))
    torch.testing.assert_close(projection.depth, torch.tensor([-1.0, 2.0]))
    torch.testing.assert_close(projection.uv[1], torch.tensor([10.0, 10.0]))
    assert torch.isfinite(projection.uv).all()


def test_resize_intrinsics_hand_computation() -> None:
    camera = intrinsics_matrix(100.0, 80.0, 31.5, 23.5)  # principal point at the centre of 64 x 48
    resized = resize_intrinsics(camera, from_size=(48, 64), to_size=(24, 16))
    # sx = 16/64 = 0.25, sy = 24/48 = 0.5; c' = (c + 0.5) s - 0.5 keeps the centre at the centre
    expected = intrinsics_matrix(25.0, 40.0, 7.5, 11.5)
    torch.testing.assert_close(resized, expected)


def test_resize_intrinsics_agrees_with_area_downsampling_of_an_image() -> None:
    image = torch.zeros(1, 1, 32, 32)
    image[..., 12:14, 20:22] = 1.0  # a 2x2 block centred at (u, v) = (20.5, 12.5)
    small = F.interpolate(image, size=(16, 16), mode="area")[0, 0]
    bright = (small == small.max()).nonzero()[0]  # (row, col)
    camera = intrinsics_matrix(1.0, 1.0, 20.5, 12.5)  # the block sits at the principal point
    resized = resize_intrinsics(camera, (32, 32), (16, 16))
    torch.testing.assert_close(resized[:2, 2], torch.tensor([bright[1], bright[0]], dtype=torch.float32))


def test_crop_intrinsics_hand_computation() -> None:
    camera = intrinsics_matrix(100.0, 80.0, 300.0, 200.0)
    cropped = crop_intrinsics(camera, top=50, left=120)
    torch.testing.assert_close(cropped, intrinsics_matrix(100.0, 80.0, 180.0, 150.0))
    point = torch.tensor([[1.0, -0.5, 4.0]])
    shifted = project(point, camera).uv - torch.tensor([120.0, 50.0])
    torch.testing.assert_close(project(point, cropped).uv, shifted)


def test_pixel_grid_holds_u_v_at_row_v_column_u() -> None:
    grid = pixel_grid(3, 4)
    assert grid.shape == (3, 4, 2)
    torch.testing.assert_close(grid[2, 1], torch.tensor([1.0, 2.0]))
