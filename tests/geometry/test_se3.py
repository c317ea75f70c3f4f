"""SE(3) helpers against hand-solved transforms, OpenCV's Rodrigues and torch.linalg.inv."""

import math

import cv2
import numpy as np
import torch

from letsmap.geometry import (
    axis_angle_to_rotation,
    compose_poses,
    invert_pose,
    make_pose,
    relative_pose,
    transform_points,
)


def test_make_pose_places_rotation_translation_and_broadcasts() -> None:
    rotation = torch.eye(3)
    translation = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    pose = make_pose(rotation, translation)
    assert pose.shape == (2, 4, 4)
    expected = torch.tensor([[1.0, 0, 0, 4], [0, 1, 0, 5], [0, 0, 1, 6], [0, 0, 0, 1]])
    torch.testing.assert_close(pose[1], expected)


def test_axis_angle_quarter_turn_about_z_maps_x_to_y() -> None:
    rotation = axis_angle_to_rotation(torch.tensor([0.0, 0.0, math.pi / 2]))
    torch.testing.assert_close(rotation @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0]))


def test_axis_angle_matches_opencv_rodrigues_and_zero_is_identity() -> None:
    vectors = torch.randn(16, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    ours = axis_angle_to_rotation(vectors)
    opencv = np.stack([cv2.Rodrigues(v.numpy())[0] for v in vectors])
    np.testing.assert_allclose(ours.numpy(), opencv, atol=1e-10)
    torch.testing.assert_close(axis_angle_to_rotation(torch.zeros(3)), torch.eye(3))


def test_invert_pose_matches_matrix_inverse() -> None:
    generator = torch.Generator().manual_seed(1)
    pose = make_pose(
        axis_angle_to_rotation(torch.randn(5, 3, generator=generator, dtype=torch.float64)),
        torch.randn(5, 3, generator=generator, dtype=torch.float64) * 10,
    )
    torch.testing.assert_close(invert_pose(pose), torch.linalg.inv(pose))
    assert invert_pose(pose).dtype == torch.float64


def test_compose_poses_chains_in_float64() -> None:
    shift_x = make_pose(torch.eye(3), torch.tensor([1.0, 0.0, 0.0]))
    turn = make_pose(axis_angle_to_rotation(torch.tensor([0.0, 0.0, math.pi / 2])), torch.zeros(3))
    composed = compose_poses(shift_x, turn, shift_x)
    assert composed.dtype == torch.float64
    # shift_x @ turn @ shift_x sends the origin to (1, 0, 0) + turn(1, 0, 0) = (1, 1, 0)
    torch.testing.assert_close(composed[:3, 3], torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))


def test_relative_pose_maps_points_of_a_into_b() -> None:
    pose_a = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    pose_b = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64))
    a_to_b = relative_pose(pose_a, pose_b)
    # the origin of a sits at world (1, 0, 0), i.e. at (1, 0, -2) in b
    torch.testing.assert_close(a_to_b[:3, 3], torch.tensor([1.0, 0.0, -2.0], dtype=torch.float64))


def test_relative_pose_keeps_centimetres_far_from_the_world_origin() -> None:
    far = torch.tensor([123456.78, -98765.43, 321.0], dtype=torch.float64)
    pose_a = make_pose(torch.eye(3, dtype=torch.float64), far)
    pose_b = make_pose(torch.eye(3, dtype=torch.float64), far + torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64))
    a_to_b = relative_pose(pose_a, pose_b)
    assert a_to_b.dtype == torch.float64
    torch.testing.assert_close(a_to_b[0, 3], torch.tensor(-0.01, dtype=torch.float64), atol=1e-9, rtol=0)


def test_transform_points_rotates_then_translates_with_broadcasting() -> None:
    turn = axis_angle_to_rotation(torch.tensor([0.0, 0.0, math.pi / 2]))
    pose = make_pose(turn, torch.tensor([0.0, 0.0, 5.0])).to(torch.float64)[None]  # [1, 4, 4]
    points = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]])  # [1, 2, 3]
    moved = transform_points(pose, points)
    assert moved.dtype == torch.float32
    torch.testing.assert_close(moved, torch.tensor([[[0.0, 1.0, 5.0], [-2.0, 0.0, 5.0]]]))
