"""Training augmentations: a hand-checked horizontal flip (image, BEV, intrinsics, rig) and colour jitter."""

from __future__ import annotations

import math

import torch

from letsmap.data.augment import AugmentConfig, ColourJitterConfig, flip_horizontally, jitter_colours
from letsmap.data.batch import Sample
from letsmap.data.source import DatasetSource, WindowDataset
from letsmap.geometry.camera import intrinsics_matrix, project
from letsmap.geometry.se3 import invert_pose, transform_points


def yaw(angle: float, forward: float) -> torch.Tensor:
    """Ego pose turning by ``angle`` about the camera y axis after moving ``forward`` along z."""
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, forward], [0, 0, 0, 1]], dtype=torch.float64)


def window() -> Sample:
    """Two timesteps, two cameras (camera 1 0.5 m to the right of camera 0), a 2 x 4 image and BEV."""
    images = torch.zeros(2, 2, 3, 2, 4)
    images[0, 0, :, 0, 1] = 1.0  # a white pixel at row 0, column 1 of camera 0 at t0
    bev = torch.full((2, 4), 255, dtype=torch.int64)
    bev[1, 0] = 5  # near row, leftmost column
    right = torch.eye(4)
    right[0, 3] = 0.5
    return Sample(
        images=images,
        intrinsics=intrinsics_matrix(2.0, 2.0, 1.0, 0.5).expand(2, 3, 3).clone(),
        cam_to_ego=torch.stack([torch.eye(4), right]),
        ego_poses=torch.stack([torch.eye(4, dtype=torch.float64), yaw(0.3, 2.0)])[:, None].repeat(1, 2, 1, 1),  # [T, C]
        sample_id="seq;0000000000",
        bev=bev,
    )


def test_a_flip_mirrors_image_and_bev_columns_together_and_the_rig_with_them() -> None:
    sample = window()
    flipped = flip_horizontally(sample)
    assert flipped.images[0, 0, 0, 0].tolist() == [0.0, 0.0, 1.0, 0.0]  # column 1 -> 4 - 1 - 1 = 2
    assert flipped.bev[1].tolist() == [255, 255, 255, 5]  # leftmost BEV column -> rightmost
    assert flipped.intrinsics[0, 0, 2].item() == 2.0  # cx 1 -> W - 1 - cx
    assert torch.equal(flipped.cam_to_ego[0], torch.eye(4))  # camera 0 keeps its place ...
    assert flipped.cam_to_ego[1, :3, 3].tolist() == [-0.5, 0.0, 0.0]  # ... camera 1 moves to its left
    assert torch.allclose(flipped.ego_poses[1, 0], yaw(-0.3, 2.0))  # the turn is mirrored, the advance kept
    # a world point seen by camera 1 at t1: its mirror image lands on the mirrored pixel
    point = torch.tensor([[1.5, 0.2, 6.0]], dtype=torch.float64)
    seen = project(transform_points(invert_pose(sample.cam_to_world()[1, 1]), point).float(), sample.intrinsics[1])
    mirrored = point * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)  # camera 0 at t0 is the world frame
    camera = transform_points(invert_pose(flipped.cam_to_world()[1, 1]), mirrored).float()
    again = project(camera, flipped.intrinsics[1])
    assert torch.allclose(again.uv[0, 0], 3 - seen.uv[0, 0], atol=1e-5)
    assert torch.allclose(again.uv[0, 1], seen.uv[0, 1]) and torch.allclose(again.depth, seen.depth)


def test_colour_jitter_uses_one_draw_for_every_image_of_the_window() -> None:
    images = torch.rand(2, 3, 3, 4, 5, generator=torch.Generator().manual_seed(0)) * 0.5
    brighter = jitter_colours(images, ColourJitterConfig(brightness=(1.5, 1.5)), torch.Generator().manual_seed(1))
    assert torch.allclose(brighter, images * 1.5)
    flat = jitter_colours(images, ColourJitterConfig(contrast=(0.0, 0.0)), torch.Generator().manual_seed(1))
    assert torch.allclose(flat.amax(dim=(-3, -2, -1)), flat.amin(dim=(-3, -2, -1)))  # each image its mean grey
    config = ColourJitterConfig(brightness=(0.8, 1.2))
    drawn = jitter_colours(images, config, torch.Generator().manual_seed(2))
    ratio = drawn / images
    assert torch.allclose(ratio, ratio.flatten()[0]) and not torch.allclose(ratio, torch.ones(()))


class _OneWindow(DatasetSource):
    def __init__(self, augmentation: AugmentConfig) -> None:
        self.augmentation = augmentation

    def ids(self, split: str) -> list[str]:
        return ["seq;0000000000"]

    def labelled_ids(self, split: str) -> list[str]:
        return self.ids(split)

    def group(self, sample_id: str) -> str:
        return "seq"

    def fixed_split(self, name: str) -> list[str]:
        return []

    def window(self, sample_id: str) -> Sample:
        return window()


def test_only_training_windows_are_augmented_and_the_draw_depends_on_seed_and_index() -> None:
    source = _OneWindow(AugmentConfig(horizontal_flip=1.0))
    assert torch.equal(WindowDataset(source, ["seq;0000000000"])[0].bev, window().bev)  # evaluation: never
    train = WindowDataset(source, ["seq;0000000000"], augment_seed=3)[0]
    assert torch.equal(train.bev, window().bev.flip(-1))
    jitter = _OneWindow(AugmentConfig(colour_jitter=ColourJitterConfig(brightness=(0.5, 1.5))))
    first, again = (WindowDataset(jitter, ["seq;0000000000"], augment_seed=3)[0] for _ in range(2))
    other = WindowDataset(jitter, ["seq;0000000000"], augment_seed=4)[0]
    assert torch.equal(first.images, again.images) and not torch.equal(first.images, other.images)
    assert not AugmentConfig().active
