"""The KITTI odometry benchmark's files: paths, ``calib.txt`` and ``poses/NN.txt`` (with writers for tests).

Layout under the root (sequence folders are two digits, frames six)::

    sequences/<NN>/image_0|image_1/<%06d>.png   rectified grayscale stereo pair (left, right)
    sequences/<NN>/image_2|image_3/<%06d>.png   rectified colour pair, where present
    sequences/<NN>/calib.txt                    'P0: 12 numbers' .. 'P3:' 3x4 projections of
                                                cam0-rectified points; other lines ('Tr:') ignored
    sequences/<NN>/times.txt                    optional timestamps (not read)
    poses/<NN>.txt                              per frame a row-major 3x4 cam0-to-world pose

Stereo depth written by ``letsmap data stereo-depth`` lives in a separate cache root as
``sequences/<NN>/depth_<i>/<%06d>.png`` (KITTI depth PNGs, see ``images``) for camera image_<i>.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from letsmap.api import (
    DataFormatError,
    MissingDataError,
    check_finite,
    check_intrinsics,
    check_pose,
    require_dir,
    require_file,
)

CAMERAS = ("image_0", "image_1", "image_2", "image_3")


def frame_name(frame: int) -> str:
    """Odometry frame file stem, e.g. 9 -> ``000009``."""
    return f"{frame:06d}"


def sequence_dir(root: Path, sequence: str) -> Path:
    return root / "sequences" / sequence


def _known(camera: str) -> str:
    if camera not in CAMERAS:
        raise ValueError(f"unknown KITTI odometry camera {camera!r}; expected one of {CAMERAS}")
    return camera


def image_dir(root: Path, sequence: str, camera: str) -> Path:
    """``sequences/<NN>/image_<i>/``."""
    return sequence_dir(root, sequence) / _known(camera)


def image_path(root: Path, sequence: str, camera: str, frame: int) -> Path:
    return image_dir(root, sequence, camera) / f"{frame_name(frame)}.png"


def calib_path(root: Path, sequence: str) -> Path:
    return sequence_dir(root, sequence) / "calib.txt"


def poses_path(root: Path, sequence: str) -> Path:
    return root / "poses" / f"{sequence}.txt"


def depth_dir(depth_root: Path, sequence: str, camera: str) -> Path:
    """``<depth_root>/sequences/<NN>/depth_<i>/`` for camera ``image_<i>``."""
    return sequence_dir(depth_root, sequence) / _known(camera).replace("image_", "depth_")


def depth_path(depth_root: Path, sequence: str, camera: str, frame: int) -> Path:
    return depth_dir(depth_root, sequence, camera) / f"{frame_name(frame)}.png"


def cameras_on_disk(root: Path, sequence: str) -> list[str]:
    """The camera folders a sequence has, in camera order."""
    folder = require_dir(sequence_dir(root, sequence), "a KITTI odometry sequence with image_0/, image_1/, calib.txt")
    return [c for c in CAMERAS if (folder / c).is_dir()]


def frames_on_disk(folder: Path) -> list[int]:
    """Sorted frame numbers of the ``<%06d>.png`` images of a camera folder (at least one)."""
    require_dir(folder, "camera images <%06d>.png")
    frames = sorted(int(name[:-4]) for name in os.listdir(folder) if name.endswith(".png") and name[:-4].isdigit())
    if not frames:
        raise MissingDataError(folder / "000000.png", "camera images <%06d>.png in this folder")
    return frames


def read_calib(path: Path, cameras: list[str]) -> dict[str, np.ndarray]:
    """{camera: [3, 4] float64 projection} for ``cameras``; only their ``P<i>:`` lines are required."""
    require_file(path, "KITTI odometry calib.txt with lines 'P0: <12 numbers>' .. 'P3: ...'")
    lines: dict[str, str] = {}
    numbers: dict[str, int] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        key, sep, values = line.partition(":")
        if sep:
            lines[key.strip()], numbers[key.strip()] = values, number
    projections = {}
    for camera in cameras:
        key = f"P{camera.removeprefix('image_')}"
        if key not in lines:
            raise DataFormatError(path, f"no line '{key}:' (the projection of camera {camera}); it has {sorted(lines)}")
        try:
            values = [float(v) for v in lines[key].split()]
        except ValueError as error:
            raise DataFormatError(path, f"line '{key}:' is not numeric ({error})") from error
        if len(values) != 12:
            raise DataFormatError(path, f"line '{key}:' has {len(values)} numbers, expected 12 (a 3x4 matrix)")
        projection = np.array(values, dtype=np.float64).reshape(3, 4)
        check_finite(path, f"line {numbers[key]} ('{key}:')", projection)
        check_intrinsics(path, f"line {numbers[key]} ('{key}:')", projection[:, :3])
        if projection[1, 0] != 0 or not np.allclose(projection[2, :3], [0, 0, 1]) or projection[0, 0] <= 0:
            raise DataFormatError(path, f"line '{key}:' is not a rectified projection K [I | t] "
                                        "(K upper triangular, last row 0 0 1)")
        projections[camera] = projection
    return projections


def camera_position(projection: np.ndarray) -> np.ndarray:
    """``[3]`` centre of a rectified camera in cam0-rectified coordinates: ``P = K [I | -c]``, so ``c = -K^-1 P[:, 3]``.

    The rotation is the identity (rectified); for the grayscale pair ``c = (-P[0, 3] / P[0, 0], 0, 0)``.
    """
    return -np.linalg.solve(projection[:, :3], projection[:, 3])


def write_calib(path: Path, projections: dict[str, np.ndarray]) -> None:
    """Write ``P<i>:`` lines for {camera: [3, 4]} (floats round-trip exactly)."""
    lines = [f"P{camera.removeprefix('image_')}: " + " ".join(repr(float(v)) for v in np.asarray(p).ravel())
             for camera, p in sorted(projections.items())]  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def read_poses(path: Path) -> np.ndarray:
    """``[N, 4, 4]`` float64 cam0-to-world poses, one per frame in file order (frame = line number - 1)."""
    require_file(path, "KITTI odometry poses: per frame one line of 12 numbers (3x4 cam0-to-world, row-major)")
    poses = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 12:
            raise DataFormatError(path, f"line {number} has {len(fields)} numbers, expected 12")
        pose = np.eye(4)
        try:
            pose[:3] = np.array([float(v) for v in fields], dtype=np.float64).reshape(3, 4)
        except ValueError as error:
            raise DataFormatError(path, f"line {number} is not numeric ({error})") from error
        check_pose(path, f"line {number}", pose)
        poses.append(pose)
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def write_poses(path: Path, poses: np.ndarray) -> None:
    """Write ``[N, 4, 4]`` poses as the benchmark's 12-number lines (floats round-trip exactly)."""
    lines = [" ".join(repr(float(v)) for v in pose[:3].ravel()) for pose in np.asarray(poses, dtype=np.float64)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
