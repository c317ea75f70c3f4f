"""KITTI-360 ``data_poses/<seq>/poses.txt``: per row a frame index and a 3x4 IMU-to-world pose.

Only frames listed here are usable; the file skips frames where the vehicle stood still or
localisation failed, so frame indices are not contiguous.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from letsmap.api import DataFormatError, check_pose, require_file


def read_poses(path: Path) -> dict[int, np.ndarray]:
    """{frame: [4, 4] float64 pose-(IMU)-to-world}, in file order."""
    text = require_file(path, "KITTI-360 poses.txt: rows 'frame r00 r01 r02 t0 ... r22 t2' (13 numbers)")
    poses: dict[int, np.ndarray] = {}
    for number, line in enumerate(text.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 13:
            raise DataFormatError(path, f"line {number} has {len(fields)} numbers, expected 13")
        try:
            frame = int(fields[0])
            pose = np.eye(4)
            pose[:3] = np.array([float(v) for v in fields[1:]], dtype=np.float64).reshape(3, 4)
        except ValueError as error:
            raise DataFormatError(path, f"line {number} is not numeric ({error})") from error
        check_pose(path, f"line {number}", pose)
        poses[frame] = pose
    return poses


def write_poses(path: Path, poses: dict[int, np.ndarray]) -> None:
    """Write poses.txt from {frame: [4, 4] pose-to-world}; floats round-trip exactly."""
    lines = []
    for frame in sorted(poses):
        values = " ".join(repr(float(v)) for v in np.asarray(poses[frame], dtype=np.float64)[:3].ravel())
        lines.append(f"{frame} {values}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
