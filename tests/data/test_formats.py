"""Round trips of every on-disk writer/reader pair, and parsing of official-style files."""

from __future__ import annotations

from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest

from letsmap.api import DataFormatError, read_rgb
from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.formats import kitti360_layout

OFFICIAL_PERSPECTIVE = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 7.880000e+02 0.000000e+00 6.870000e+02 0.000000e+00 7.860000e+02 3.170000e+02 0 0 1
S_rect_00: 1.408000e+03 3.760000e+02
R_rect_00: 1 0 0 0 1 0 0 0 1
P_rect_00: 5.523000e+02 0 6.820000e+02 0 0 5.523000e+02 2.380000e+02 0 0 0 1 0
S_rect_01: 1.408000e+03 3.760000e+02
R_rect_01: 0 -1 0 1 0 0 0 0 1
P_rect_01: 5.523000e+02 0 6.820000e+02 -3.300000e+02 0 5.523000e+02 2.380000e+02 0 0 0 1 0
"""

OFFICIAL_YAML = """%YAML:1.0
---
model_type: MEI
camera_name: image_02
image_width: 1400
image_height: 1400
mirror_parameters:
   xi: 2.2134047507854890e+00
distortion_parameters:
   k1: 1.6798235660113681e-02
   k2: 1.6548773243373522e+00
   p1: 4.2223943394772046e-04
   p2: 4.2462134260997584e-04
projection_parameters:
   gamma1: 1.3363220825849971e+03
   gamma2: 1.3357883350012958e+03
   u0: 7.1694323510126321e+02
   v0: 7.0576498308221585e+02
"""


def test_official_perspective_parses(tmp_path: Path) -> None:
    path = tmp_path / "perspective.txt"
    path.write_text(OFFICIAL_PERSPECTIVE)
    cameras = formats.read_perspective(path)
    assert cameras["image_00"].size == (1408, 376)
    np.testing.assert_array_equal(cameras["image_00"].intrinsics, [[552.3, 0, 682], [0, 552.3, 238], [0, 0, 1]])
    assert cameras["image_01"].projection[0, 3] == -330.0
    np.testing.assert_array_equal(cameras["image_01"].rectification, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A proper rotation [3, 3] with every digit random (the readers refuse non-orthonormal ones)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q * np.sign(np.linalg.det(q))


def random_pose(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = random_rotation(rng), rng.normal(size=3) * scale
    return pose


def random_projection(rng: np.random.Generator) -> np.ndarray:
    """[3, 4] with positive focal lengths."""
    projection = rng.normal(size=(3, 4))
    projection[0, 0], projection[1, 1] = 500 + rng.random(), 500 + rng.random()
    return projection


def test_perspective_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    cameras = {
        name: formats.RectifiedCamera(random_projection(rng), random_rotation(rng), (64, 32))
        for name in ("image_00", "image_01")
    }
    formats.write_perspective(tmp_path / "p.txt", cameras)
    back = formats.read_perspective(tmp_path / "p.txt")
    for name, camera in cameras.items():
        np.testing.assert_array_equal(back[name].projection, camera.projection)
        np.testing.assert_array_equal(back[name].rectification, camera.rectification)
        assert back[name].size == camera.size


def test_cam_to_pose_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    transforms = {}
    for name in kitti360_layout.CAMERAS:
        transforms[name] = random_pose(rng)
    formats.write_cam_to_pose(tmp_path / "c.txt", transforms)
    back = formats.read_cam_to_pose(tmp_path / "c.txt")
    assert list(back) == list(transforms)
    for name in transforms:
        np.testing.assert_array_equal(back[name], transforms[name])


def test_a_calibration_value_that_is_not_a_number_is_named_not_dropped(tmp_path: Path) -> None:
    path = tmp_path / "perspective.txt"
    path.write_text(OFFICIAL_PERSPECTIVE.replace("P_rect_01: 5.523000e+02", "P_rect_01: 5,523000e+02"))
    with pytest.raises(formats.DataFormatError, match="'P_rect_01' should hold 12 numbers"):
        formats.read_perspective(path)
    transforms = tmp_path / "calib_cam_to_pose.txt"
    transforms.write_text("image_00: 1 0 0 0 0 1 0 0 0 0 1 0\nimage_02: 1 0 0 0 0 1 0 O 0 0 1 0\n")
    with pytest.raises(formats.DataFormatError, match="'image_02' should hold 12 numbers"):
        formats.read_cam_to_pose(transforms)


def test_official_mei_yaml_parses_and_round_trips(tmp_path: Path) -> None:
    (tmp_path / "image_02.yaml").write_text(OFFICIAL_YAML)
    mei = formats.read_mei_yaml(tmp_path / "image_02.yaml")
    assert (mei.width, mei.height, mei.camera_name) == (1400, 1400, "image_02")
    assert mei.xi == 2.2134047507854890 and mei.k2 == 1.6548773243373522 and mei.v0 == 705.76498308221585
    formats.write_mei_yaml(tmp_path / "copy.yaml", mei)
    assert formats.read_mei_yaml(tmp_path / "copy.yaml") == mei


def test_poses_round_trip_keeps_gaps(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    poses = {}
    for frame in (3, 4, 9):
        poses[frame] = random_pose(rng, scale=100)
    formats.write_poses(tmp_path / "poses.txt", poses)
    back = formats.read_poses(tmp_path / "poses.txt")
    assert list(back) == [3, 4, 9]
    for frame in poses:
        np.testing.assert_array_equal(back[frame], poses[frame])


def test_rgb_and_depth_png_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)
    formats.write_rgb(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(formats.read_rgb(tmp_path / "a.png"), rgb)
    depth = np.array([[0.0, 1.5, 80.25], [3.0, 0.0, 12.75]], dtype=np.float32)
    formats.write_depth_png(tmp_path / "d.png", depth)
    np.testing.assert_array_equal(formats.read_depth_png(tmp_path / "d.png"), depth)


def test_bev_rotation_puts_stored_rows_lateral_and_columns_near_to_far() -> None:
    # In-memory bev[r, c]: row 0 farthest, column = lateral (left to right).
    bev = np.array([[1, 2, 3], [4, 5, 6]])  # 2 depth rows x 3 lateral columns
    stored = formats.stored_from_bev(bev)
    # stored[i, j]: i lateral from left, j depth from near (bev row 1) to far (bev row 0).
    np.testing.assert_array_equal(stored, [[4, 1], [5, 2], [6, 3]])
    np.testing.assert_array_equal(formats.bev_from_stored(stored), bev)


def test_bev_and_front_labels_round_trip_through_metadata(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    bev = rng.choice([0, 2, 6, 255], size=(6, 5))
    fv = rng.choice([1, 3, 255], size=(4, 8))
    sample_id = "2013_05_28_drive_0000_sync;0000000009"
    ortho = formats.LabelMetadata()
    ortho.images[sample_id] = formats.write_bev_label(tmp_path, sample_id, bev)
    front = formats.LabelMetadata()
    k, pose = np.diag([2.0, 3.0, 1.0]), np.eye(4)
    front.images[sample_id] = formats.write_front_label(tmp_path, sample_id, fv, k, pose)
    formats.write_metadata(tmp_path, "ortho", ortho)
    formats.write_metadata(tmp_path, "front", front)

    ortho_back = formats.read_metadata(tmp_path, "ortho")
    assert ortho_back.meta["categories"] == list(formats.BEV_CLASSES)
    assert ortho_back.images[sample_id]["size"] == [5, 6]  # stored rotated: lateral x depth
    np.testing.assert_array_equal(formats.read_bev_label(tmp_path, ortho_back.images[sample_id]), bev)
    front_back = formats.read_metadata(tmp_path, "front")
    np.testing.assert_array_equal(formats.read_front_label(tmp_path, front_back.images[sample_id]), fv)
    np.testing.assert_array_equal(front_back.images[sample_id]["cam_intrinsic"], k)


def test_release_style_encoding_with_crowd_segments_decodes(tmp_path: Path) -> None:
    # As PanopticBEV stores it: several instance segments share a class; index 255 void.
    stored = np.array([[0, 1, 2], [3, 255, 1]], dtype=np.uint8)
    formats.write_index_png(formats.bev_mask_path(tmp_path, "s;0000000001"), stored)
    record = {"id": "s;0000000001", "cat": [255, 6, 6, 0], "iscrowd": [0, 0, 0, 0], "size": [2, 3]}
    classes = formats.read_bev_label(tmp_path, record)
    np.testing.assert_array_equal(formats.stored_from_bev(classes), [[255, 6, 6], [0, 255, 6]])


def test_metadata_is_plain_msgpack_readable_without_our_code(tmp_path: Path) -> None:
    metadata = formats.LabelMetadata(images={"a;0000000001": {"id": "a;0000000001", "cat": [255, 1]}})
    formats.write_metadata(tmp_path, "ortho", metadata)
    raw = msgpack.unpackb((tmp_path / "metadata_ortho.bin").read_bytes(), raw=False)
    assert raw["images"] == [{"id": "a;0000000001", "cat": [255, 1]}]
    assert raw["meta"]["num_stuff"] == 4


def test_splits_and_image_map_round_trip(tmp_path: Path) -> None:
    ids = ["s;0000000001", "s;0000000005"]
    formats.write_split(formats.split_path(tmp_path, "train"), ids)
    assert formats.read_split(formats.split_path(tmp_path, "train")) == ids
    assert formats.percentage_split_path(tmp_path, 1.0).name == "train_1.txt"
    assert formats.percentage_split_path(tmp_path, 0.1).name == "train_0.1.txt"
    mapping = {"s;0000000001": "data_2d_raw/s/image_00/data_rect/0000000001.png"}
    formats.write_image_map(formats.image_map_path(tmp_path), mapping)
    assert formats.read_image_map(formats.image_map_path(tmp_path)) == mapping


def test_nuscenes_table_round_trip_and_quaternion(tmp_path: Path) -> None:
    records = [{"token": "t1", "translation": [1.0, 2.0, 3.0], "rotation": [np.cos(0.25), 0, 0, np.sin(0.25)]}]
    formats.write_table(tmp_path, "v1.0-mini", "ego_pose", records)
    table = formats.read_table(tmp_path, "v1.0-mini", "ego_pose")
    pose = formats.pose_matrix(table["t1"])
    # (w, x, y, z) = (cos 0.25, 0, 0, sin 0.25): rotation of 0.5 rad about +z.
    expected = np.array([[np.cos(0.5), -np.sin(0.5), 0], [np.sin(0.5), np.cos(0.5), 0], [0, 0, 1]])
    np.testing.assert_allclose(pose[:3, :3], expected, atol=1e-12)
    np.testing.assert_array_equal(pose[:3, 3], [1, 2, 3])


def test_missing_and_corrupt_files_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(formats.MissingDataError, match="poses.txt.*13 numbers"):
        formats.read_poses(tmp_path / "poses.txt")
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(formats.DataFormatError, match="broken.png.*corrupt"):
        formats.read_rgb(bad)
    (tmp_path / "poses2.txt").write_text("1 2 3\n")
    with pytest.raises(formats.DataFormatError, match="line 1 has 3 numbers"):
        formats.read_poses(tmp_path / "poses2.txt")
    (tmp_path / "metadata_ortho.bin").write_bytes(b"\xc1\xc1")
    with pytest.raises(formats.DataFormatError, match="metadata_ortho.bin"):
        formats.read_metadata(tmp_path, "ortho")
    formats.write_index_png(formats.bev_mask_path(tmp_path, "s;0000000002"), np.array([[0, 7]]))
    with pytest.raises(formats.DataFormatError, match=r"\[7\] have no entry"):
        formats.read_bev_label(tmp_path, {"id": "s;0000000002", "cat": [255, 1]})


def test_a_camera_image_must_be_8_bit_colour(tmp_path: Path) -> None:
    """A grayscale or 16-bit frame is not one of a colour camera's images; RGBA loses its alpha."""
    cv2.imwrite(str(tmp_path / "gray.png"), np.zeros((4, 6), dtype=np.uint8))
    cv2.imwrite(str(tmp_path / "deep.png"), np.zeros((4, 6, 3), dtype=np.uint16))
    rgba = np.zeros((4, 6, 4), dtype=np.uint8)
    rgba[..., 2], rgba[..., 3] = 200, 7  # red in BGRA order, an alpha that must not leak into the colours
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    with pytest.raises(DataFormatError, match="gray.png: a 1-channel uint8 image"):
        read_rgb(tmp_path / "gray.png")
    with pytest.raises(DataFormatError, match="deep.png: a 3-channel uint16 image"):
        read_rgb(tmp_path / "deep.png")
    assert read_rgb(tmp_path / "rgba.png").tolist() == [[[200, 0, 0]] * 6] * 4
