"""KITTI-360 calibration files: perspective.txt, calib_cam_to_pose.txt, image_0X.yaml (MEI).

Values are written with Python's shortest round-trip float repr, so a written file reads back
bit-exactly; the readers also accept the official files (``%e`` values, extra keys ignored).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from letsmap.api import DataFormatError, check_finite, check_intrinsics, check_pose, check_rotation, require_file


def _format_values(values: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel())


def _read_key_values(path: Path, expected: str) -> dict[str, np.ndarray | str]:
    """Lines ``key: v1 v2 ...`` -> {key: float64 values}, or the raw text of a non-numeric line.

    Non-numeric lines (``calib_time: 09-Jan-2012 13:57:47``) are kept as text so that ``_take``
    can say a key it needs is not numeric rather than missing.
    """
    entries: dict[str, np.ndarray | str] = {}
    for number, line in enumerate(require_file(path, expected).read_text().splitlines(), start=1):
        key, sep, rest = line.partition(":")
        if not sep:
            if line.strip():
                raise DataFormatError(path, f"line {number} is not 'key: values': {line!r}")
            continue
        try:
            entries[key.strip()] = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            entries[key.strip()] = rest.strip()
            continue
        check_finite(path, f"line {number} ('{key.strip()}')", entries[key.strip()])
    return entries


def _take(entries: dict[str, np.ndarray | str], key: str, size: int, path: Path) -> np.ndarray:
    if key not in entries:
        raise DataFormatError(path, f"key '{key}' with {size} numbers is missing")
    values = entries[key]
    if isinstance(values, str):
        raise DataFormatError(path, f"key '{key}' should hold {size} numbers, got {values!r}")
    if values.size != size:
        raise DataFormatError(path, f"key '{key}' has {values.size} numbers, expected {size}")
    return values


@dataclass(frozen=True)
class RectifiedCamera:
    """One rectified perspective camera of perspective.txt."""

    projection: np.ndarray  # [3, 4] float64 P_rect_0X (intrinsics = projection[:, :3])
    rectification: np.ndarray  # [3, 3] float64 R_rect_0X (unrectified -> rectified camera)
    size: tuple[int, int]  # (width, height) S_rect_0X

    @property
    def intrinsics(self) -> np.ndarray:
        """``[3, 3]`` pinhole matrix; the 4th column of P (stereo baseline) is not intrinsic."""
        return self.projection[:, :3].copy()


def read_perspective(path: Path) -> dict[str, RectifiedCamera]:
    """perspective.txt -> {"image_00": ..., "image_01": ...} (P_rect, R_rect, S_rect per camera).

    image_02/03 are added when the file has their keys (the synthetic world's pinhole side views).
    """
    entries = _read_key_values(path, "KITTI-360 perspective.txt with P_rect_0X, R_rect_0X, S_rect_0X")
    cameras: dict[str, RectifiedCamera] = {}
    for index in ("00", "01") + tuple(i for i in ("02", "03") if f"P_rect_{i}" in entries):
        size = _take(entries, f"S_rect_{index}", 2, path)
        camera = RectifiedCamera(
            projection=_take(entries, f"P_rect_{index}", 12, path).reshape(3, 4),
            rectification=_take(entries, f"R_rect_{index}", 9, path).reshape(3, 3),
            size=(int(round(size[0])), int(round(size[1]))),
        )
        check_intrinsics(path, f"key 'P_rect_{index}'", camera.intrinsics)
        check_rotation(path, f"key 'R_rect_{index}'", camera.rectification)
        if min(camera.size) < 1:
            raise DataFormatError(path, f"key 'S_rect_{index}': image size must be positive, got {camera.size}")
        cameras[f"image_{index}"] = camera
    return cameras


def write_perspective(path: Path, cameras: dict[str, RectifiedCamera]) -> None:
    """Write perspective.txt for image_00 and image_01 (and image_02/03 if given; only rectified keys)."""
    lines = []
    for name in sorted(cameras):
        camera, index = cameras[name], name[-2:]
        lines.append(f"S_rect_{index}: {_format_values(np.array(camera.size, dtype=np.float64))}")
        lines.append(f"R_rect_{index}: {_format_values(camera.rectification)}")
        lines.append(f"P_rect_{index}: {_format_values(camera.projection)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def read_cam_to_pose(path: Path) -> dict[str, np.ndarray]:
    """calib_cam_to_pose.txt -> {"image_0X": [4, 4] float64 camera-to-pose (IMU) transform}."""
    entries = _read_key_values(path, "KITTI-360 calib_cam_to_pose.txt: 'image_0X: 12 numbers' per camera")
    transforms = {}
    for key in entries:
        matrix = np.eye(4)
        matrix[:3] = _take(entries, key, 12, path).reshape(3, 4)
        check_pose(path, f"key '{key}'", matrix)
        transforms[key] = matrix
    return transforms


def write_cam_to_pose(path: Path, transforms: dict[str, np.ndarray]) -> None:
    """Write calib_cam_to_pose.txt from {"image_0X": [4, 4] camera-to-pose}."""
    lines = [f"{name}: {_format_values(np.asarray(t)[:3])}" for name, t in transforms.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


@dataclass(frozen=True)
class MeiCalibration:
    """Unified (MEI) omnidirectional camera model of a KITTI-360 fisheye (image_02/03.yaml)."""

    camera_name: str
    width: int
    height: int
    xi: float
    k1: float
    k2: float
    p1: float
    p2: float
    gamma1: float
    gamma2: float
    u0: float
    v0: float


_MEI_SECTIONS = {
    "mirror_parameters": ("xi",),
    "distortion_parameters": ("k1", "k2", "p1", "p2"),
    "projection_parameters": ("gamma1", "gamma2", "u0", "v0"),
}


def read_mei_yaml(path: Path) -> MeiCalibration:
    """image_0X.yaml (OpenCV YAML; its ``%YAML:1.0`` first line is skipped) -> MeiCalibration."""
    lines = require_file(path, "KITTI-360 fisheye calibration (MEI model yaml)").read_text().splitlines()
    values: dict[str, str] = {}
    for line in lines[1:]:
        key, sep, value = line.partition(":")
        if sep and value.strip():
            values[key.strip()] = value.strip()
    if values.get("model_type", "MEI") != "MEI":
        raise DataFormatError(path, f"model_type is {values['model_type']!r}, expected MEI")
    numeric = ("image_width", "image_height") + tuple(k for keys in _MEI_SECTIONS.values() for k in keys)
    missing = [k for k in numeric if k not in values]
    if missing:
        raise DataFormatError(path, f"keys {missing} are missing")
    try:
        parsed = {k: float(values[k]) for k in numeric}
    except ValueError as error:
        raise DataFormatError(path, f"non-numeric calibration value ({error})") from error
    check_finite(path, "calibration values", np.array(list(parsed.values())))
    if parsed["gamma1"] <= 0 or parsed["gamma2"] <= 0 or parsed["image_width"] < 1 or parsed["image_height"] < 1:
        raise DataFormatError(path, "gamma1, gamma2, image_width and image_height must be positive")
    return MeiCalibration(
        camera_name=values.get("camera_name", path.stem),
        width=int(parsed.pop("image_width")),
        height=int(parsed.pop("image_height")),
        **parsed,
    )


def write_mei_yaml(path: Path, mei: MeiCalibration) -> None:
    """Write image_0X.yaml in the layout of the KITTI-360 release."""
    lines = [
        "%YAML:1.0",
        "---",
        "model_type: MEI",
        f"camera_name: {mei.camera_name}",
        f"image_width: {mei.width}",
        f"image_height: {mei.height}",
    ]
    for section, keys in _MEI_SECTIONS.items():
        lines.append(f"{section}:")
        lines.extend(f"   {key}: {getattr(mei, key)!r}" for key in keys)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def pinhole_as_mei(camera_name: str, intrinsics: np.ndarray, width: int, height: int) -> MeiCalibration:
    """The MEI calibration of a plain pinhole camera (xi = 0, no distortion).

    With xi = 0 the MEI projection is ``gamma * x / z + u0``, so a generator that renders
    image_02/03 as pinhole views can store them in the fisheye layout and the kitti360 plugin
    (fisheye_rotation_deg = (0, 0), same K as image_00) gives them back unchanged.
    """
    k = np.asarray(intrinsics, dtype=np.float64)
    return MeiCalibration(
        camera_name, width, height, xi=0.0, k1=0.0, k2=0.0, p1=0.0, p2=0.0,
        gamma1=float(k[0, 0]), gamma2=float(k[1, 1]), u0=float(k[0, 2]), v0=float(k[1, 2]),
    )
