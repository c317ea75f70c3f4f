"""Readers refuse non-finite and implausible numbers (NaN poses, zero focal lengths, skewed rotations)
with the file and the line, key or record, instead of a crash or an empty loss far away."""

from __future__ import annotations

from pathlib import Path

import pytest

from letsmap.builtins.datasets import formats
from letsmap.builtins.datasets.formats import kitti_odometry
from letsmap.builtins.datasets.formats.nuscenes_tables import check_pose_records

IDENTITY_ROW = "1 0 0 0 0 1 0 0 0 0 1 0"
PERSPECTIVE = (
    "S_rect_00: 64 32\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_00: FX 0 32 0 0 50 16 0 0 0 1 0\n"
    "S_rect_01: 64 32\nR_rect_01: R01\nP_rect_01: 50 0 32 -25 0 50 16 0 0 0 1 0\n"
)


@pytest.mark.parametrize(
    ("name", "text", "read", "message"),
    [
        ("poses.txt", f"0 {IDENTITY_ROW}\n1 1 0 0 nan 0 1 0 0 0 0 1 0\n", formats.read_poses,
         "line 2: holds a non-finite"),
        ("poses.txt", f"0 {IDENTITY_ROW}\n5 2 0 0 0 0 1 0 0 0 0 1 0\n", formats.read_poses,
         "line 2: rotation is not orthonormal"),
        ("perspective.txt", PERSPECTIVE.replace("FX", "0").replace("R01", "1 0 0 0 1 0 0 0 1"),
         formats.read_perspective, "key 'P_rect_00': focal lengths must be positive"),
        ("perspective.txt", PERSPECTIVE.replace("FX", "inf").replace("R01", "1 0 0 0 1 0 0 0 1"),
         formats.read_perspective, "line 3 ('P_rect_00'): holds a non-finite"),
        ("perspective.txt", PERSPECTIVE.replace("FX", "50").replace("R01", "1 0 0 0 1.01 0 0 0 1"),
         formats.read_perspective, "key 'R_rect_01': rotation is not orthonormal"),
        ("calib_cam_to_pose.txt", "image_00: 1 0 0 0 0 1 0 0 0 0 -1 0\n", formats.read_cam_to_pose,
         "key 'image_00': rotation is not orthonormal"),
        ("00.txt", f"{IDENTITY_ROW}\n1 0 0 0 0 1 0 0 0 0 1 nan\n", kitti_odometry.read_poses,
         "line 2: holds a non-finite"),
    ],
)
def test_kitti_readers_name_the_file_and_line_of_a_bad_number(tmp_path: Path, name, text, read, message) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(formats.DataFormatError, match=rf"{name}: {message}".replace("(", r"\(").replace(")", r"\)")):
        read(path)


@pytest.mark.parametrize("fy", ["0", "nan"])
def test_odometry_calibration_with_a_zero_or_nan_focal_length_is_refused(tmp_path: Path, fy: str) -> None:
    path = tmp_path / "calib.txt"
    path.write_text(f"P0: 700 0 600 0 0 {fy} 180 0 0 0 1 0\n")
    with pytest.raises(formats.DataFormatError, match=r"calib.txt: line 1 \('P0:'\)"):
        kitti_odometry.read_calib(path, ["image_0"])


@pytest.mark.parametrize(
    "change",
    [{"translation": [0.0, float("nan"), 0.0]}, {"rotation": [0, 0, 0, 0]},
     {"camera_intrinsic": [[0.0, 0, 7.5], [0, 10.0, 3.5], [0, 0, 1]]}],
)
def test_nuscenes_pose_records_are_checked_naming_table_and_token(tmp_path: Path, change: dict) -> None:
    good = {"translation": [1.0, 0.0, 1.5], "rotation": [1.0, 0, 0, 0],
            "camera_intrinsic": [[10.0, 0, 7.5], [0, 10.0, 3.5], [0, 0, 1]]}
    lidar = {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "camera_intrinsic": []}
    check_pose_records(tmp_path, "v1.0-mini", "calibrated_sensor", {"ok": good, "lidar": lidar})
    with pytest.raises(formats.DataFormatError, match=r"calibrated_sensor.json: record 'c_front'"):
        check_pose_records(tmp_path, "v1.0-mini", "calibrated_sensor", {"ok": good, "c_front": good | change})
