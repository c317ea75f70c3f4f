"""The kitti360 plugin on a fixture tree in the exact KITTI-360 / KITTI-360-BEV layouts."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.fisheye import mei_project, virtual_view_rotation
from letsmap.builtins.datasets.formats import DataFormatError, MeiCalibration, MissingDataError, kitti360_layout
from letsmap.builtins.datasets.kitti360 import Kitti360Config, build_kitti360, letsmap_datasets
from letsmap.data import collate
from letsmap.data.source import WindowDataset
from tests.data.kitti360_tree import SEQUENCES, Kitti360Tree, write_tree

TRAIN, VAL = SEQUENCES


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Kitti360Tree:
    return write_tree(tmp_path_factory.mktemp("kitti360"))


def _config(tree: Kitti360Tree, **overrides: object) -> Kitti360Config:
    values = dict(root=tree.root, bev_root=tree.bev_root, cameras=["image_00", "image_01", "image_02", "image_03"],
                  timesteps=[0, 1, 2], image_size=(16, 48), fit="stretch", val_sequences=[VAL],
                  fisheye_rotation_deg=(0.0, -15.0))
    values.update(overrides)
    return Kitti360Config(**values)


def test_windows_skip_unposed_frames_and_split_by_sequence(
    tree: Kitti360Tree, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO):
        source = build_kitti360(_config(tree))
    # posed frames 0 1 2 4 5 6 7 (3 has no pose); windows of 3 posed frames start at 0 1 2 4 5.
    assert source.ids("train") == [kitti360_layout.sample_id_of(TRAIN, f) for f in (0, 1, 2, 4, 5)]
    assert all(i.startswith(VAL) for i in source.ids("val"))
    assert source.labelled_ids("train") == [kitti360_layout.sample_id_of(TRAIN, f) for f in (0, 2, 4)]
    assert source.group(source.ids("val")[0]) == VAL
    assert "1 frames with images but no pose" in caplog.text
    gap = [r for r in caplog.records if r.levelno == logging.WARNING and "no line in" in r.getMessage()]
    assert len(gap) == 2 and "(e.g. frame 3)" in gap[0].getMessage()  # frame 3 of each sequence: a deleted line
    assert source.fixed_split("train_1") == sorted(tree.bev)[:2]
    assert source.fixed_split("train") == sorted(i for i in tree.bev if i.startswith(TRAIN))


def test_window_gives_aligned_frames_calibration_poses_and_labels(tree: Kitti360Tree) -> None:
    source = build_kitti360(_config(tree, fv_masks=True))
    sample = source.window(kitti360_layout.sample_id_of(TRAIN, 2))  # frames 2, 4, 5
    assert sample.images.shape == (3, 4, 3, 16, 48)
    red = (sample.images[:, :2, 0, 0, 0] * 255).round()  # [T, 2 perspective cams]
    np.testing.assert_array_equal(red, [[16, 16], [32, 32], [40, 40]])
    blue = (sample.images[0, :2, 2, 0, 0] * 255).round()
    np.testing.assert_array_equal(blue, [0, 40])
    for t, frame in enumerate((2, 4, 5)):
        np.testing.assert_array_equal(sample.ego_poses[t].numpy(), np.stack([tree.poses[TRAIN][frame]] * 4))
    assert sample.ego_poses.dtype == torch.float64
    np.testing.assert_allclose(sample.intrinsics[0], tree.perspective["image_00"].intrinsics)
    np.testing.assert_allclose(sample.intrinsics[2], tree.perspective["image_00"].intrinsics)  # virtual view
    rect = tree.perspective["image_01"].rectification
    expected = tree.cam_to_pose["image_01"].copy()
    expected[:3, :3] = expected[:3, :3] @ rect.T
    np.testing.assert_allclose(sample.cam_to_ego[1], expected, atol=1e-6)
    fisheye = tree.cam_to_pose["image_02"].copy()
    fisheye[:3, :3] = virtual_view_rotation(0.0, -15.0)
    np.testing.assert_allclose(sample.cam_to_ego[2], fisheye, atol=1e-6)
    np.testing.assert_array_equal(sample.bev.numpy(), tree.bev[sample.sample_id])
    np.testing.assert_array_equal(sample.fv_semantics[0].numpy(), tree.fv[sample.sample_id])
    assert (sample.fv_semantics[1:] == 255).all()


def test_unlabelled_window_carries_an_all_void_map(tree: Kitti360Tree) -> None:
    sample = build_kitti360(_config(tree)).window(kitti360_layout.sample_id_of(TRAIN, 1))
    assert sample.bev.shape == (6, 5) and (sample.bev == 255).all()


def test_fisheye_virtual_view_matches_hand_computation(tree: Kitti360Tree) -> None:
    sample = build_kitti360(_config(tree)).window(kitti360_layout.sample_id_of(TRAIN, 0))
    # Virtual pixel (24, 8) is the principal point: direction (0, 0, 1). Rotated by
    # Rx(-15 deg): (0, sin 15, cos 15) = (0, 0.258819, 0.965926). MEI with xi = 1:
    # y = 0.258819 / 1.965926 = 0.131652, r^2 = 0.017332, factor = 1 + 0.1 r^2 = 1.0017332,
    # v = 12 * 0.131652 * 1.0017332 + 19.5 = 21.0826, u = 19.5. Pattern R = 4u, G = 4v.
    pixel = (sample.images[0, 2, :, 8, 24] * 255).round()
    assert pixel[0].item() == 78
    assert pixel[1].item() == round(4 * 21.0826)
    np.testing.assert_array_equal(sample.images[0, 2], sample.images[0, 3])  # yaw 0: mirror is identity


def test_mei_projection_and_rotation_by_hand() -> None:
    mei = MeiCalibration("image_02", 41, 41, xi=1.0, k1=0.0, k2=0.0, p1=0, p2=0, gamma1=10, gamma2=10, u0=20, v0=20)
    # (1, 0, 1): unit (0.7071, 0, 0.7071) -> x / (z + 1) = tan(22.5 deg) = 0.414214 -> u = 24.14214.
    np.testing.assert_allclose(mei_project(np.array([1.0, 0, 1]), mei), [20 + 10 * (math.sqrt(2) - 1), 20])
    # Ry(90 deg) turns the view's forward (0, 0, 1) into the fisheye's +x.
    np.testing.assert_allclose(virtual_view_rotation(90, 0) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    # Rx(-90 deg): forward becomes +y (down) in the camera frame y-down convention.
    np.testing.assert_allclose(virtual_view_rotation(0, -90) @ [0, 0, 1], [0, 1, 0], atol=1e-12)


def test_cover_crop_adjusts_intrinsics(tree: Kitti360Tree) -> None:
    source = build_kitti360(_config(tree, cameras=["image_00"], image_size=(16, 32), fit="cover_crop", bev_root=None))
    sample = source.window(source.ids("train")[0])
    # 16x48 already covers 16x32: no resize, centre crop drops 8 columns on the left.
    np.testing.assert_allclose(sample.intrinsics[0], [[20, 0, 16], [0, 20, 8], [0, 0, 1]])
    green = (sample.images[0, 0, 1, 0] * 255).round()
    np.testing.assert_array_equal(green, np.arange(8, 40))
    assert sample.bev is None


def test_dataloader_with_workers_and_pinned_memory(tree: Kitti360Tree) -> None:
    source = build_kitti360(_config(tree))
    dataset = WindowDataset(source, source.labelled_ids("train"))
    loader = DataLoader(dataset, batch_size=2, num_workers=2, collate_fn=collate, pin_memory=torch.cuda.is_available())
    batches = list(loader)
    assert [b.shape for b in batches] == [(2, 3, 4, 16, 48), (1, 3, 4, 16, 48)]
    assert batches[0].bev.shape == (2, 6, 5)


def test_plugin_spec_registers_the_config_and_factory() -> None:
    (spec,) = letsmap_datasets()
    assert spec.kind == "kitti360" and spec.config is Kitti360Config and spec.factory is build_kitti360


def test_missing_inputs_name_the_expected_path(tree: Kitti360Tree, tmp_path: Path) -> None:
    with pytest.raises(MissingDataError, match="perspective.txt"):
        build_kitti360(_config(tree, root=tmp_path))
    with pytest.raises(KeyError, match="not the start of a complete window"):
        build_kitti360(_config(tree)).window(kitti360_layout.sample_id_of(TRAIN, 3))


def test_missing_and_corrupt_images(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    tree = write_tree(tmp_path, frames=range(0, 5), unposed=())
    kitti360_layout.image_path(tree.root, TRAIN, "image_02", 1).unlink()
    corrupt = kitti360_layout.image_path(tree.root, TRAIN, "image_00", 4)
    corrupt.write_bytes(b"\x89PNG truncated")
    with caplog.at_level(logging.WARNING):
        source = build_kitti360(_config(tree))
    # windows of 3 start at 0 1 2; those touching frame 1 (0 and 1) are dropped and counted.
    assert source.ids("train") == [kitti360_layout.sample_id_of(TRAIN, 2)]
    assert "2 windows dropped because an image file is missing" in caplog.text
    with pytest.raises(DataFormatError, match=r"0000000004\.png.*corrupt"):
        source.window(kitti360_layout.sample_id_of(TRAIN, 2))


def test_val_frames_split_keeps_val_frames_out_of_train_windows(tree: Kitti360Tree) -> None:
    source = build_kitti360(_config(tree, val_frames=(4, 4)))
    # TRAIN windows (posed frames): 0:[0 1 2] train, 1:[1 2 4] and 2:[2 4 5] dropped, 4:[4 5 6] val, 5:[5 6 7] train.
    assert source.ids("train") == [kitti360_layout.sample_id_of(TRAIN, f) for f in (0, 5)]
    assert source.ids("val") == [kitti360_layout.sample_id_of(TRAIN, 4)] + [
        kitti360_layout.sample_id_of(VAL, f) for f in (0, 1, 2, 4, 5)
    ]
    assert source.labelled_ids("train") == [kitti360_layout.sample_id_of(TRAIN, 0)]


def test_depth_of_cameras_without_a_depth_folder_is_invalid(tmp_path: Path) -> None:
    tree = write_tree(tmp_path)
    depth = np.full((16, 48), 7.5, dtype=np.float32)
    for sequence in SEQUENCES:
        for frame in range(8):
            formats.write_depth_png(kitti360_layout.depth_path(tree.root, sequence, "image_00", frame), depth)
    source = build_kitti360(_config(tree, cameras=["image_00", "image_01"], bev_root=None, depth=True))
    sample = source.window(kitti360_layout.sample_id_of(TRAIN, 0))
    assert sample.depth.shape == (3, 2, 16, 48)
    assert (sample.depth[:, 0] == 7.5).all() and (sample.depth[:, 1] == 0).all()
    with pytest.raises(MissingDataError, match="depth PNG"):
        build_kitti360(_config(tree, cameras=["image_01", "image_00"], bev_root=None, depth=True)).window(
            kitti360_layout.sample_id_of(TRAIN, 0)
        )  # camera 0 (image_01) has no depth: its files are required


def test_labels_are_cropped_as_skyeye_and_their_extent_comes_from_metadata_and_resolution(tree: Kitti360Tree) -> None:
    """Stored [lateral 5, depth 6] -> crop (4 lateral, 4 forward): the first 4 lateral, the 4 nearest depths."""
    sample_id = kitti360_layout.sample_id_of(TRAIN, 2)
    whole = build_kitti360(_config(tree, bev={"resolution": 0.5}))
    assert whole.window(sample_id).bev.shape == (6, 5)
    assert whole.bev_extent() == formats.BevRaster(resolution=0.5).spec((6, 5))
    cropped = build_kitti360(_config(tree, bev={"resolution": 2.0, "crop": (4, 4)}))
    np.testing.assert_array_equal(cropped.window(sample_id).bev.numpy(), tree.bev[sample_id][2:, :4])
    extent = cropped.bev_extent()
    assert (extent.x_min, extent.x_max, extent.z_min, extent.z_max) == (-4.0, 4.0, 0.0, 8.0)
    with pytest.raises(DataFormatError, match=r"metadata_ortho.bin.*5 x 6 px .*data.bev.crop = \[768, 704\]"):
        build_kitti360(_config(tree, bev={"resolution": 0.0744, "crop": (768, 704)}))


def test_labelled_frames_are_the_same_whatever_the_window_and_cameras(tree: Kitti360Tree) -> None:
    wide = build_kitti360(_config(tree, timesteps=[0, 1, 2, 3], camera_frame_offsets={"image_02": 2}, fv_masks=True))
    single = build_kitti360(_config(tree, cameras=["image_00"], timesteps=[0], fv_masks=True))
    labelled = [kitti360_layout.sample_id_of(TRAIN, f) for f in (0, 2, 4, 6)]  # posed even frames
    assert single.labelled_ids("train") == labelled and len(wide.labelled_ids("train")) < len(labelled)
    for split in ("train", "val"):
        assert wide.labelled_frames(split) == single.labelled_frames(split) == single.labelled_ids(split)
    frame = wide.frame(labelled[-1])  # frame 6 starts no window of the wide config
    reference = single.window(labelled[-1])  # camera 0 at t0 alone
    assert frame.images.shape == (1, 1, 3, 16, 48)
    for name in ("images", "intrinsics", "cam_to_ego", "ego_poses", "bev", "fv_semantics"):
        torch.testing.assert_close(getattr(frame, name), getattr(reference, name), rtol=0, atol=0)
    with pytest.raises(KeyError, match="not a posed frame"):
        wide.frame(kitti360_layout.sample_id_of(TRAIN, 3))  # frame 3 has no pose
