"""SkyEye's plugins: where the warped t0 grid lands in a future frame, the window's loss weights, the lifting."""

from __future__ import annotations

import math

import pytest
import torch

from letsmap.builtins.heads.fv_semantic import FvSemanticHead, FvSemanticHeadConfig
from letsmap.builtins.lifting.skyeye import SkyEyeLifting, SkyEyeLiftingConfig
from letsmap.builtins.pretext.skyeye_fv import (
    SkyEyeFrontView,
    SkyEyeFvConfig,
    frustum_depths,
    frustum_features,
    window_weights,
)
from letsmap.builtins.pretext.skyeye_pseudo_bev import pseudo_labels
from letsmap.data.batch import Batch
from letsmap.geometry.se3 import relative_pose
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.parts import FeatureMap, HeadInputs, ModelOutputs, VoxelFeatures

GRID = VoxelGridSpec(voxel_size=1.0, nx=8, ny=2, nz=8, x_min=-4.0, y_min=-1.0, z_min=0.0)
FEATURE_SIZE = (4, 8)  # (h, w): pixel centres u = 0..7, v = 0..3
K = torch.tensor([[[7 / 3, 0.0, 4.0], [0.0, 7.0, 2.0], [0.0, 0.0, 1.0]]])  # a 1 m offset at 3.5 m is 1 px in u


def motion(yaw_deg: float, translation: tuple[float, float, float]) -> torch.Tensor:
    """Camera-at-t-to-camera-at-t0 transform: a rotation about the camera's y axis (down) and a translation."""
    angle = math.radians(yaw_deg)
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, :3] = torch.tensor([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0],
                                 [-math.sin(angle), 0, math.cos(angle)]], dtype=torch.float64)
    pose[:3, 3] = torch.tensor(translation, dtype=torch.float64)
    return pose


def one_voxel(i: int, j: int, k: int) -> torch.Tensor:
    volume = torch.zeros(1, 1, *GRID.shape)
    volume[0, 0, j, k, i] = 1.0  # [B, F, Y, Z, X]
    return volume


WORLD_0 = motion(30.0, (100.0, -2.0, 5000.0))  # camera 0's pose at t0 in the world: far from the origin


@pytest.mark.parametrize(
    ("voxel", "camera_motion", "cell"),
    [
        # voxel centre (1.5, 0.5, 5.5); 2 m forward it is at (1.5, 0.5, 3.5): depth slice 3, pixel u 5, v 3
        ((5, 1, 5), motion(0.0, (0.0, 0.0, 2.0)), (3, 3, 5)),
        # voxel centre (3.5, 0.5, 1.5); turned 90 deg right it is at (-1.5, 0.5, 3.5): slice 3, u 3, v 3
        ((7, 1, 1), motion(90.0, (0.0, 0.0, 0.0)), (3, 3, 3)),
    ],
    ids=["forward-2m", "yaw-90deg"],
)
def test_a_voxel_warped_by_a_known_motion_lands_in_the_right_cell(voxel, camera_motion, cell) -> None:
    world_t = WORLD_0 @ camera_motion  # camera 0 at t, as a dataset gives the poses
    frustum = frustum_features(one_voxel(*voxel), GRID, K, relative_pose(world_t, WORLD_0)[None], FEATURE_SIZE,
                               frustum_depths(GRID, None, torch.device("cpu")))
    assert frustum.shape == (1, 1, GRID.nz, *FEATURE_SIZE)  # [B, F, D, h, w]
    found = divmod(int(frustum.argmax()), FEATURE_SIZE[0] * FEATURE_SIZE[1])
    assert (found[0], *divmod(found[1], FEATURE_SIZE[1])) == cell  # (depth slice, v, u)
    assert frustum[(0, 0, *cell)].item() == pytest.approx(1.0, abs=1e-4)
    unmoved = frustum_features(one_voxel(*voxel), GRID, K, torch.eye(4, dtype=torch.float64)[None], FEATURE_SIZE,
                               frustum_depths(GRID, None, torch.device("cpu")))
    assert unmoved[(0, 0, *cell)].item() == pytest.approx(0.0, abs=1e-6)  # without the warp it is elsewhere


def _batch(world_poses: list[torch.Tensor], fv_window: torch.Tensor) -> Batch:
    steps = len(world_poses)
    height, width = FEATURE_SIZE
    return Batch(
        images=torch.zeros(1, steps, 1, 3, height, width), intrinsics=K[:, None], cam_to_ego=torch.eye(4)[None, None],
        ego_poses=torch.stack(world_poses)[None, :, None], sample_ids=["s"], fv_window=fv_window,
    )


def _outputs(volume: torch.Tensor, head: torch.nn.Module) -> ModelOutputs:
    voxels = VoxelFeatures(volume, torch.ones(1, 1, *GRID.shape, dtype=torch.bool))
    return ModelOutputs(voxels=voxels, grid=GRID, heads={"fv": head})


def _identity_head(classes: int = 1) -> FvSemanticHead:
    head = FvSemanticHead(FvSemanticHeadConfig(classes=classes, stride=1), HeadInputs(classes, 1, GRID))
    with torch.no_grad():
        head.classifier.weight.copy_(torch.eye(classes)[:, :, None, None])
        head.classifier.bias.zero_()
    return head


def test_the_pretext_reads_camera_0s_poses_of_the_frame_it_supervises() -> None:
    """Through the batch's poses: the voxel 2 m ahead appears in frame 1 at pixel (u 5, v 3), not in frame 0."""
    batch = _batch([WORLD_0, WORLD_0 @ motion(0.0, (0.0, 0.0, 2.0))], torch.zeros(1, 2, *FEATURE_SIZE))
    task = SkyEyeFrontView(SkyEyeFvConfig())
    outputs = _outputs(one_voxel(5, 1, 5), _identity_head())
    later = task.frame_logits(outputs, batch, 1)[0, 0]  # [h, w]: mean over the ray's 8 depth samples
    assert divmod(int(later.argmax()), FEATURE_SIZE[1]) == (3, 5)
    assert later[3, 5].item() == pytest.approx(1 / GRID.nz, abs=1e-5)
    assert task.frame_logits(outputs, batch, 0)[0, 0, 3, 5].item() < 0.5 / GRID.nz  # at t0 no ray sample hits it


def test_window_weights_fall_linearly_from_1_to_0_2() -> None:
    assert window_weights(1.0, 0.2, 6).tolist() == pytest.approx([1.0, 0.84, 0.68, 0.52, 0.36, 0.2])
    assert window_weights(1.0, 0.2, 1).tolist() == [1.0]


def test_the_loss_is_the_weighted_mean_of_the_frame_losses_with_sky_and_vegetation_ignored() -> None:
    torch.manual_seed(0)
    steps, classes = 4, 10
    poses = [WORLD_0 @ motion(0.0, (0.0, 0.0, 0.5 * t)) for t in range(steps)]
    truth = torch.randint(0, classes, (1, steps, *FEATURE_SIZE), dtype=torch.uint8)
    head = FvSemanticHead(FvSemanticHeadConfig(classes=classes, stride=1), HeadInputs(3, 1, GRID))
    outputs = _outputs(torch.randn(1, 3, *GRID.shape), head)
    task = SkyEyeFrontView(SkyEyeFvConfig())
    out = task(outputs, _batch(poses, truth))
    expected = sum(w * out.logs[f"fv_t{t}"] for t, w in enumerate(window_weights(1.0, 0.2, steps).tolist())) / steps
    assert out.loss.item() == pytest.approx(expected, rel=1e-5)
    assert out.loss.requires_grad

    only_ignored = torch.where(truth % 2 == 0, 3, 5).to(torch.uint8)  # vegetation and sky: nothing supervised
    out = task(outputs, _batch(poses, only_ignored))
    assert out.loss.item() == 0.0 and all(out.logs[f"fv_t{t}"] == 0.0 for t in range(steps))


def test_the_pretext_names_what_is_missing() -> None:
    batch = _batch([WORLD_0], None)
    with pytest.raises(ValueError, match="fv_window"):
        SkyEyeFrontView(SkyEyeFvConfig())(_outputs(torch.randn(1, 1, *GRID.shape), _identity_head()), batch)
    batch = _batch([WORLD_0], torch.full((1, 1, *FEATURE_SIZE), 7, dtype=torch.uint8))
    with pytest.raises(ValueError, match="fv_window_classes"):  # class 7 for a 3-class head
        SkyEyeFrontView(SkyEyeFvConfig())(_outputs(torch.randn(1, 3, *GRID.shape), _identity_head(3)), batch)


def test_the_lifting_weights_each_voxel_by_the_probability_of_its_depth_slice() -> None:
    """One bin per Z slice, no 3D convs: a distribution peaked at slice 5 leaves the features only there."""
    lifting = SkyEyeLifting(SkyEyeLiftingConfig(features=4, depth_hidden=4, bins=GRID.nz, conv3d_layers=0), 4)
    with torch.no_grad():
        last = lifting.depth_network[-1]
        last.weight.zero_()
        last.bias.copy_(torch.full((GRID.nz,), -30.0).index_fill_(0, torch.tensor([5]), 30.0))
    image = torch.rand(1, 4, *FEATURE_SIZE) + 0.5
    voxels = lifting(FeatureMap(image, 1), K, FEATURE_SIZE, GRID, None)
    assert voxels.features.shape == (1, 4, *GRID.shape) and lifting.out_channels == 4
    energy = voxels.features.detach().abs().sum(dim=(0, 1, 2, 4))  # [Z]
    assert energy[5] > 0 and energy.sum().item() == pytest.approx(energy[5].item(), rel=1e-6)
    three_d = SkyEyeLifting(SkyEyeLiftingConfig(), 4)(FeatureMap(image, 1), K, FEATURE_SIZE, GRID, None)
    assert three_d.features.shape == (1, 64, *GRID.shape) and three_d.valid.dtype == torch.bool


def test_pseudo_labels_vote_each_frames_classes_into_the_cell_under_them() -> None:
    """Pixel (u 5, v 3) at 3.5 m: (1.5, 0.5, 3.5) at t0 -> BEV row 4 (z 3..4 of 0..8 m, far first), column 5;
    at t1, 2 m further on, the same pixel's point is (1.5, 0.5, 5.5) in t0's frame -> row 2. A car (dynamic)
    at t1 does not vote; unlabelled cells are 255."""
    classes = torch.full((1, 2, *FEATURE_SIZE), 255)
    depth = torch.zeros(1, 2, *FEATURE_SIZE)
    classes[0, 0, 3, 5], classes[0, 1, 3, 5] = 0, 0  # road at t0 and t1
    classes[0, 1, 3, 4] = 6  # a car at t1 (pixel u 4: x 0)
    depth[0, :, 3, 5] = depth[0, 1, 3, 4] = 3.5
    to_reference = torch.stack([torch.eye(4, dtype=torch.float64), motion(0.0, (0.0, 0.0, 2.0))])[None]
    labels = pseudo_labels(classes, depth, K, to_reference, GRID, (GRID.nz, GRID.nx), 8, torch.tensor([4, 5, 6, 7]))
    assert labels.shape == (1, GRID.nz, GRID.nx)
    assert labels[0, 4, 5] == 0 and labels[0, 2, 5] == 0
    assert (labels == 255).sum() == GRID.nz * GRID.nx - 2  # the car at t1 left no vote
