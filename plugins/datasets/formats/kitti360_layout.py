"""Where each KITTI-360 raw file lives under the dataset root (REFERENCE.md section 2)."""

from __future__ import annotations

from pathlib import Path

PERSPECTIVE_CAMERAS = ("image_00", "image_01")  # rectified stereo pair
FISHEYE_CAMERAS = ("image_02", "image_03")  # MEI fisheyes
CAMERAS = PERSPECTIVE_CAMERAS + FISHEYE_CAMERAS


def frame_name(frame: int) -> str:
    """KITTI-360 frame file stem, e.g. 9 -> ``0000000009``."""
    return f"{frame:010d}"


def image_path(root: Path, sequence: str, camera: str, frame: int, rectified: bool | None = None) -> Path:
    """``data_2d_raw/<seq>/image_00|01/data_rect/<frame>.png`` or ``image_02|03/data_rgb/...``.

    ``rectified=True`` puts a side camera in ``image_02|03/data_rect/`` too: the synthetic
    world's deviation, which writes pinhole side views (calibrated by P_rect_02/03).
    """
    if camera not in CAMERAS:
        raise ValueError(f"unknown KITTI-360 camera {camera!r}; expected one of {CAMERAS}")
    if rectified is None:
        rectified = camera in PERSPECTIVE_CAMERAS
    folder = "data_rect" if rectified else "data_rgb"
    return root / "data_2d_raw" / sequence / camera / folder / f"{frame_name(frame)}.png"


def depth_path(root: Path, sequence: str, camera: str, frame: int) -> Path:
    """``data_depth/<seq>/image_0X/<frame>.png``: KITTI depth PNG (written by the synthetic world)."""
    return root / "data_depth" / sequence / camera / f"{frame_name(frame)}.png"


def poses_path(root: Path, sequence: str) -> Path:
    """``data_poses/<seq>/poses.txt``."""
    return root / "data_poses" / sequence / "poses.txt"


def calibration_dir(root: Path) -> Path:
    """``calibration/`` holding perspective.txt, calib_cam_to_pose.txt and image_0X.yaml."""
    return root / "calibration"


def perspective_path(root: Path) -> Path:
    return calibration_dir(root) / "perspective.txt"


def cam_to_pose_path(root: Path) -> Path:
    return calibration_dir(root) / "calib_cam_to_pose.txt"


def fisheye_yaml_path(root: Path, camera: str) -> Path:
    """``calibration/image_02.yaml`` or ``image_03.yaml``."""
    if camera not in FISHEYE_CAMERAS:
        raise ValueError(f"{camera!r} is not a fisheye camera; expected one of {FISHEYE_CAMERAS}")
    return calibration_dir(root) / f"{camera}.yaml"


def sequence_of(sample_id: str) -> tuple[str, int]:
    """Split a sample id ``<seq>;<%010d frame>`` into (sequence, frame)."""
    sequence, sep, frame = sample_id.partition(";")
    if not sep or not frame.isdigit():
        raise ValueError(f"sample id {sample_id!r} is not '<sequence>;<%010d frame>'")
    return sequence, int(frame)


def sample_id_of(sequence: str, frame: int) -> str:
    """The sample id ``<seq>;<%010d frame>`` used by KITTI-360-BEV."""
    return f"{sequence};{frame_name(frame)}"
