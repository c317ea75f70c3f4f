"""The kitti_odometry plugin and ``letsmap data stereo-depth`` on fixture trees in the benchmark's layout.

Fixture images encode where they came from: grayscale ``value = 8 * frame + 40 * camera index``
(image_0/1 stored as single-channel PNGs as in the benchmark); colour image_2 holds ``R = 8 *
frame``, ``G = column``, ``B = 80``. The excerpt test reads the real KITTI stereo excerpt when
the shared data folder has it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from pydantic import ValidationError
from typer.testing import CliRunner

from letsmap.builtins.datasets.formats import DataFormatError, MissingDataError, read_depth_png, write_rgb
from letsmap.builtins.datasets.formats import kitti_odometry as odometry
from letsmap.builtins.datasets.kitti_odometry import KittiOdometryConfig, build_kitti_odometry, letsmap_datasets
from letsmap.builtins.datasets.stereo_depth import StereoParams, depth_from_disparity, sgbm_disparity
from letsmap.cli import app

EXCERPT = Path(__file__).parents[2].parent / "shared" / "data" / "kitti-odometry-excerpt"
K = np.array([[20.0, 0, 20.0], [0, 20.0, 6.0], [0, 0, 1]])
BASELINE = 0.5
COLOUR_OFFSET = np.array([45.38, -0.113, 0.0038])  # KITTI-like P2[:, 3]: the camera is also shifted in y, z
runner = CliRunner()


@dataclass
class OdometryTree:
    root: Path
    poses: dict[str, np.ndarray]  # sequence -> [N, 4, 4]
    projections: dict[str, np.ndarray]


def _pose(frame: int) -> np.ndarray:
    angle = 0.03 * frame
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    pose[:3, 3] = [0.1 * frame, 0.01, 1.0 * frame]
    return pose


def write_odometry_tree(
    base: Path, sequences: tuple[str, ...] = ("00", "01"), frames: int = 10, size: tuple[int, int] = (12, 40),
    colour: bool = False,
) -> OdometryTree:  # fmt: skip
    """Sequences of ``frames`` grayscale stereo pairs (+ image_2 where ``colour``), calib.txt and poses."""
    root = base / "odometry"
    projections = {"image_0": np.hstack([K, np.zeros((3, 1))]),
                   "image_1": np.hstack([K, [[-K[0, 0] * BASELINE], [0], [0]]])}  # fmt: skip
    if colour:
        projections["image_2"] = np.hstack([K, COLOUR_OFFSET[:, None]])
    tree = OdometryTree(root, {}, projections)
    height, width = size
    for sequence in sequences:
        odometry.write_calib(odometry.calib_path(root, sequence), projections)
        tree.poses[sequence] = np.stack([_pose(f) for f in range(frames)])
        odometry.write_poses(odometry.poses_path(root, sequence), tree.poses[sequence])
        for frame in range(frames):
            for index in (0, 1):
                path = odometry.image_path(root, sequence, f"image_{index}", frame)
                path.parent.mkdir(parents=True, exist_ok=True)
                assert cv2.imwrite(str(path), np.full((height, width), 8 * frame + 40 * index, dtype=np.uint8))
            if colour:
                rgb = np.zeros((height, width, 3), dtype=np.uint8)
                rgb[..., 0], rgb[..., 1], rgb[..., 2] = 8 * frame, np.arange(width)[None, :], 80
                write_rgb(odometry.image_path(root, sequence, "image_2", frame), rgb)
    return tree


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> OdometryTree:
    return write_odometry_tree(tmp_path_factory.mktemp("kitti_odometry"), colour=True)


def _config(tree: OdometryTree, **overrides: object) -> KittiOdometryConfig:
    values = dict(root=tree.root, cameras=["image_0", "image_1"], timesteps=[0, 1, 2], image_size=(12, 40),
                  fit="stretch")  # fmt: skip
    values.update(overrides)
    return KittiOdometryConfig(**values)


def test_window_gives_poses_intrinsics_baseline_and_gray_as_three_channels(tree: OdometryTree) -> None:
    source = build_kitti_odometry(_config(tree, cameras=["image_0", "image_1", "image_2"]))
    sample = source.window("00;0000000002")  # frames 2, 3, 4
    assert sample.images.shape == (3, 3, 3, 12, 40)
    values = (sample.images[:, :2] * 255).round()  # [T, 2 gray cams, 3, H, W]
    for t, frame in enumerate((2, 3, 4)):
        for camera in (0, 1):
            assert (values[t, camera] == 8 * frame + 40 * camera).all()  # every channel holds the gray value
        np.testing.assert_array_equal(sample.ego_poses[t].numpy(), np.stack([tree.poses["00"][frame]] * 3))
    np.testing.assert_array_equal((sample.images[0, 2, :, 0, 5] * 255).round(), [16, 5, 80])  # colour image_2
    assert sample.ego_poses.dtype == torch.float64
    np.testing.assert_allclose(sample.intrinsics.numpy(), np.stack([K] * 3))
    np.testing.assert_allclose(sample.cam_to_ego[0].numpy(), np.eye(4))
    right = np.eye(4)
    right[0, 3] = BASELINE  # the right camera sits 0.5 m along cam0's +x
    np.testing.assert_allclose(sample.cam_to_ego[1].numpy(), right, atol=1e-6)
    # colour camera: P = K [I | -c], so c = -K^-1 p: z = p_z, y = (p_y - c_y z) / f, x = (p_x - c_x z) / f, negated
    tz = COLOUR_OFFSET[2]
    expected = [-(COLOUR_OFFSET[0] - 20 * tz) / 20, -(COLOUR_OFFSET[1] - 6 * tz) / 20, -tz]
    np.testing.assert_allclose(sample.cam_to_ego[2, :3, 3].numpy(), expected, atol=1e-6)
    assert sample.bev is None and sample.depth is None
    assert source.labelled_ids("train") == [] and source.group(sample.sample_id) == "00"


def test_resizing_scales_the_intrinsics(tree: OdometryTree) -> None:
    sample = build_kitti_odometry(_config(tree, image_size=(6, 20))).window("00;0000000000")
    assert sample.images.shape == (3, 2, 3, 6, 20)
    # half size, pixel centres at integers: c' = (c + 0.5) / 2 - 0.5
    np.testing.assert_allclose(sample.intrinsics[0].numpy(), [[10, 0, 9.75], [0, 10, 2.75], [0, 0, 1]])


def test_val_frames_split_keeps_val_frames_out_of_every_train_window(
    tree: OdometryTree, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO):
        source = build_kitti_odometry(_config(tree, val_frames=(4, 5), sequences=["00"]))
    # windows of frames s, s+1, s+2 start at 0..7; val: 4, 5; train windows touching 4 or 5 (2, 3) are dropped.
    assert source.ids("val") == ["00;0000000004", "00;0000000005"]
    assert source.ids("train") == [f"00;{f:010d}" for f in (0, 1, 6, 7)]
    assert "2 of them dropped from 'train'" in caplog.text
    for sample_id in source.ids("train"):
        frame = int(sample_id.split(";")[1])
        assert not {frame, frame + 1, frame + 2} & {4, 5}
    both = build_kitti_odometry(_config(tree, val_sequences=["01"]))
    assert both.ids("val") == [f"01;{f:010d}" for f in range(8)] and len(both.ids("train")) == 8
    with pytest.raises(ValueError, match="unknown split 'test'"):
        both.ids("test")
    with pytest.raises(ValidationError, match="first <= last"):
        _config(tree, val_frames=(5, 4))
    with pytest.raises(KeyError, match="not the start of a complete window"):
        both.window("00;0000000008")  # frames 8, 9, 10: 10 does not exist


def test_missing_camera_names_the_cameras_the_tree_has(tmp_path: Path) -> None:
    tree = write_odometry_tree(tmp_path, sequences=("00",), frames=3)
    with pytest.raises(MissingDataError, match=r"camera image_2 \(kitti_odometry: sequences/00 has image_0, image_1\)"):
        build_kitti_odometry(_config(tree, cameras=["image_0", "image_2"]))


def test_missing_calib_line_and_pose_count_name_the_file(tmp_path: Path) -> None:
    tree = write_odometry_tree(tmp_path, sequences=("00",), frames=3)
    calib = odometry.calib_path(tree.root, "00")
    calib.write_text(calib.read_text().splitlines()[0] + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n")  # only P0 (and Tr)
    with pytest.raises(DataFormatError, match=r"calib\.txt: no line 'P1:' \(the projection of camera image_1\)"):
        build_kitti_odometry(_config(tree))
    source = build_kitti_odometry(_config(tree, cameras=["image_0"], timesteps=[0]))  # P1 not needed
    assert len(source.ids("train")) == 3
    odometry.image_path(tree.root, "00", "image_0", 2).unlink()
    with pytest.raises(DataFormatError, match=r"poses/00\.txt: 3 poses but 2 images in .*image_0"):
        build_kitti_odometry(_config(tree, cameras=["image_0"]))


def test_plugin_spec_registers_the_config_and_factory() -> None:
    (spec,) = letsmap_datasets()
    assert spec.kind == "kitti_odometry" and spec.config is KittiOdometryConfig
    assert spec.factory is build_kitti_odometry and spec.provides.truth == ("depth",)


def _stereo_pair(shift: int, size: tuple[int, int] = (48, 160)) -> tuple[np.ndarray, np.ndarray]:
    """A textured rectified pair in which every point of the left image lies ``shift`` px to the left in the right."""
    height, width = size
    scene = np.random.default_rng(0).integers(0, 256, size=(height, width + shift)).astype(np.uint8)
    scene = cv2.GaussianBlur(scene, (3, 3), 0)
    return scene[:, :width].copy(), scene[:, shift : shift + width].copy()  # right[x - shift] = left[x]


def test_depth_from_disparity_by_hand() -> None:
    disparity = np.array([[0.0, 2.0, 4.0, -1.0]], dtype=np.float32)
    np.testing.assert_allclose(depth_from_disparity(disparity, 100.0, 0.5, 80.0), [[0, 25, 12.5, 0]])
    np.testing.assert_allclose(depth_from_disparity(disparity, 100.0, 0.5, 20.0), [[0, 0, 12.5, 0]])


def test_sgbm_recovers_a_known_shift_and_leaves_the_left_border_invalid() -> None:
    left, right = _stereo_pair(shift=7)
    disparity = sgbm_disparity(left, right, StereoParams(num_disparities=32))
    assert (disparity[:, :32] == 0).all()
    inner = disparity[4:-4, 32:]
    assert (inner > 0).mean() > 0.9
    assert abs(np.median(inner[inner > 0]) - 7) < 0.1


def test_stereo_depth_command_writes_depth_the_plugin_reads(tmp_path: Path) -> None:
    tree = write_odometry_tree(tmp_path, sequences=("00",), frames=3, size=(48, 160))
    left, right = _stereo_pair(shift=8)
    for frame in range(3):  # replace the flat fixture images by a textured pair with 8 px disparity
        for camera, image in (("image_0", left), ("image_1", right)):
            assert cv2.imwrite(str(odometry.image_path(tree.root, "00", camera, frame)), image)
    cache = tmp_path / "depth"
    result = runner.invoke(app, ["data", "stereo-depth", str(tree.root), "--out", str(cache),
                                 "--num-disparities", "32"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "00: 3 frames, baseline 0.5000 m, fx 20.000 px" in result.output
    depth = read_depth_png(odometry.depth_path(cache, "00", "image_0", 1))
    expected = K[0, 0] * BASELINE / 8  # 1.25 m
    valid = depth[4:-4, 32:] > 0
    assert valid.mean() > 0.9 and (depth[:, :32] == 0).all()
    assert abs(np.median(depth[4:-4, 32:][valid]) - expected) < 1 / 64
    assert (odometry.sequence_dir(cache, "00") / "stereo_depth.json").is_file()

    source = build_kitti_odometry(_config(tree, image_size=(48, 160), depth=True, depth_root=cache, timesteps=[0, 1]))
    sample = source.window("00;0000000000")
    assert sample.depth.shape == (2, 2, 48, 160)
    np.testing.assert_array_equal(sample.depth[1, 0].numpy(), depth)  # camera 0: the stereo depth of frame 1
    assert (sample.depth[:, 1] == 0).all()  # image_1 has no depth: invalid everywhere
    with pytest.raises(MissingDataError, match="letsmap data stereo-depth"):
        build_kitti_odometry(_config(tree, depth=True, depth_root=tmp_path / "nowhere"))


def test_stereo_depth_command_reports_a_missing_tree(tmp_path: Path) -> None:
    result = runner.invoke(app, ["data", "stereo-depth", str(tmp_path), "--out", str(tmp_path / "d")])
    assert result.exit_code == 1 and "sequences" in result.output
    bad = runner.invoke(app, ["data", "stereo-depth", str(tmp_path), "--num-disparities", "30"])
    assert bad.exit_code != 0 and "multiple of 16" in bad.output


@pytest.mark.skipif(not EXCERPT.is_dir(), reason="KITTI odometry excerpt not in ../shared/data")
def test_reads_the_real_kitti_excerpt() -> None:
    source = build_kitti_odometry(KittiOdometryConfig(root=EXCERPT, cameras=["image_0", "image_1"], timesteps=[0],
                                                      image_size=(376, 1241), fit="stretch"))  # fmt: skip
    assert len(source.ids("train")) == 51
    sample = source.window("00;0000000000")
    assert sample.images.shape == (1, 2, 3, 376, 1241)
    assert torch.equal(sample.images[0, 0, 0], sample.images[0, 0, 2])  # gray repeated
    assert abs(sample.cam_to_ego[1, 0, 3].item() - 0.537) < 0.001
    np.testing.assert_allclose(sample.intrinsics[0].numpy(), [[718.856, 0, 607.1928], [0, 718.856, 185.2157],
                                                              [0, 0, 1]], rtol=1e-6)  # fmt: skip
    first = np.array([float(v) for v in (EXCERPT / "poses" / "00.txt").read_text().split()[:12]]).reshape(3, 4)
    np.testing.assert_array_equal(sample.ego_poses[0, 0, :3].numpy(), first)
