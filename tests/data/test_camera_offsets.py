"""Per-camera frame offsets: every image of a window at its own frame, with that frame's pose.

On the real KITTI-360 rig (``kitti360_rig``) the side fisheyes' virtual views see almost nothing of
image_00's reference view at the same frame and a sizeable share of it 10 frames later; views yawed toward
the front see more of it at the same frame, and the paper recipes take those.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from letsmap.builtins.datasets.formats import kitti360_layout, read_poses
from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360
from letsmap.data.batch import Sample
from letsmap.geometry.camera import backproject, pixel_grid, project
from letsmap.geometry.sampling import in_image
from letsmap.geometry.se3 import relative_pose, transform_points
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe
from tests.data.kitti360_rig import SEQUENCE, street_depth, write_rig_tree
from tests.data.kitti360_tree import SEQUENCES, Kitti360Tree, write_tree

PAPER_PRETRAIN = Path(__file__).resolve().parents[2] / "recipes" / "paper" / "kitti360" / "pretrain.toml"
SIDE_CAMERAS = ("image_02", "image_03")
SMALL_VIEW = (112, 336)  # the paper's 448x1344 / 4: the shares below barely depend on the resolution


@pytest.fixture(scope="module")
def rig_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_rig_tree(tmp_path_factory.mktemp("kitti360-rig"))


def reference_overlap(sample: Sample, timestep: int, camera: int, near: float = 3.0, far: float = 40.0) -> float:
    """Share of image_00's street points at t0 (depth in [near, far]) that land inside view (timestep, camera)."""
    _, _, _, height, width = sample.images.shape
    depth = street_depth(sample.intrinsics[0], sample.cam_to_ego[0], (height, width)).reshape(-1)  # [HW]
    kept = (depth >= near) & (depth <= far)
    points = backproject(pixel_grid(height, width).reshape(-1, 2).double()[kept], depth[kept],
                         sample.intrinsics[0].double())  # [N, 3] camera 0 at t0
    poses = sample.cam_to_world()  # [T, C, 4, 4]
    seen = project(transform_points(relative_pose(poses[0, 0], poses[timestep, camera]), points),
                   sample.intrinsics[camera].double())
    return ((seen.depth > 0.1) & in_image(seen.uv, height, width)).double().mean().item()


def _rig_sample(root: Path, offset: int, fit: str) -> Sample:
    config = Kitti360Config(root=root, cameras=["image_00", *SIDE_CAMERAS], timesteps=[0], image_size=SMALL_VIEW,
                            fit=fit, val_sequences=[], camera_frame_offsets=dict.fromkeys(SIDE_CAMERAS, offset))
    return build_kitti360(config).window(kitti360_layout.sample_id_of(SEQUENCE, 0))


def test_side_cameras_see_the_reference_view_only_frames_later(rig_root: Path) -> None:
    same_frame = _rig_sample(rig_root, 0, "cover_crop")
    later = _rig_sample(rig_root, 10, "cover_crop")
    for camera in (1, 2):
        assert reference_overlap(same_frame, 0, camera) < 0.02  # measured 0.0 % for both
        assert reference_overlap(later, 0, camera) > 0.15  # measured 20.1 % (image_02), 17.8 % (image_03)


def test_paper_recipe_takes_the_side_views_yawed_forward_at_the_frame_and_pose_it_promises(rig_root: Path) -> None:
    data = load_recipe(PAPER_PRETRAIN, load_plugins(autoload=False).registry).recipe.data
    assert data.camera_frame_offsets == {} and data.fisheye_rotation_deg == (45.0, -15.0)
    config = data.model_copy(update={"root": rig_root, "bev_root": None, "image_size": SMALL_VIEW})
    sample = build_kitti360(config).window(kitti360_layout.sample_id_of(SEQUENCE, 0))
    poses = read_poses(kitti360_layout.poses_path(rig_root, SEQUENCE))
    for t, step in enumerate(data.timesteps):
        for c, camera in enumerate(data.cameras):
            frame = step + data.camera_frame_offsets.get(camera, 0)
            np.testing.assert_array_equal(sample.ego_poses[t, c].numpy(), poses[frame])
    for camera in (1, 2):  # yawed 45 deg forward, the same frame: 43.9 % (image_02), 43.7 % (image_03)
        assert reference_overlap(sample, 0, camera) > 0.35  # sideways 10 frames later: 25.5 % / 24.0 %


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Kitti360Tree:
    return write_tree(tmp_path_factory.mktemp("kitti360"))


def test_each_camera_reads_its_own_frame_and_pose(tree: Kitti360Tree) -> None:
    train = SEQUENCES[0]
    source = build_kitti360(Kitti360Config(
        root=tree.root, cameras=["image_00", "image_01"], timesteps=[0, 1], image_size=(16, 48), fit="stretch",
        val_sequences=[SEQUENCES[1]], camera_frame_offsets={"image_01": 2},
    ))  # fmt: skip
    # posed frames 0 1 2 4 5 6 7: image_01 runs 2 posed frames ahead, so windows start at 0 1 2 4
    assert source.ids("train") == [kitti360_layout.sample_id_of(train, f) for f in (0, 1, 2, 4)]
    sample = source.window(kitti360_layout.sample_id_of(train, 1))
    frames = [[1, 4], [2, 5]]  # [T][C]
    red = (sample.images[:, :, 0, 0, 0] * 255).round()  # the tree writes 8 * frame into red
    np.testing.assert_array_equal(red.numpy(), 8 * np.array(frames))
    expected = np.array([[tree.poses[train][f] for f in row] for row in frames])
    np.testing.assert_array_equal(sample.ego_poses.numpy(), expected)
    moved = sample.cam_to_world()[0, 1] @ torch.linalg.inv(sample.cam_to_world()[0, 0])
    assert not torch.allclose(moved, torch.eye(4, dtype=torch.float64))  # image_01 moved with the ego


def test_an_offset_of_the_reference_camera_is_refused(tree: Kitti360Tree) -> None:
    with pytest.raises(ValidationError, match=r"camera_frame_offsets: image_00 is camera 0"):
        Kitti360Config(root=tree.root, cameras=["image_00", "image_02"], camera_frame_offsets={"image_00": 3})
