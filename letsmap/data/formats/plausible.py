"""Checks that numbers read from a dataset's files are usable: finite, positive focal lengths,
orthonormal rotations. A NaN pose or a zero focal length would otherwise surface far away (a
crash in backward, an empty loss); here the error names the file and the line or record.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from letsmap.data.formats.errors import DataFormatError

ORTHONORMAL_TOLERANCE = 1e-3  # largest |R^T R - I| entry accepted for a rotation


def check_finite(path: Path, where: str, values: np.ndarray) -> None:
    """Every value finite."""
    if not np.isfinite(np.asarray(values, dtype=np.float64)).all():
        raise DataFormatError(path, f"{where}: holds a non-finite number (nan or inf)")


def check_rotation(path: Path, where: str, rotation: np.ndarray) -> None:
    """``rotation [3, 3]`` finite, orthonormal within ORTHONORMAL_TOLERANCE, determinant +1."""
    check_finite(path, where, rotation)
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > ORTHONORMAL_TOLERANCE or np.linalg.det(rotation) <= 0:
        raise DataFormatError(
            path, f"{where}: rotation is not orthonormal (|R^T R - I| = {error:.2g}, det {np.linalg.det(rotation):.3g})"
        )


def check_pose(path: Path, where: str, pose: np.ndarray) -> None:
    """A rigid transform ``[3|4, 4]``: finite, with a proper rotation."""
    check_finite(path, where, pose)
    check_rotation(path, where, np.asarray(pose, dtype=np.float64)[:3, :3])


def check_intrinsics(path: Path, where: str, intrinsics: np.ndarray) -> None:
    """A pinhole ``[3, 3]`` (or the left 3x3 of a projection): finite, fx > 0 and fy > 0."""
    check_finite(path, where, intrinsics)
    fx, fy = float(intrinsics[0, 0]), float(intrinsics[1, 1])
    if fx <= 0 or fy <= 0:
        raise DataFormatError(path, f"{where}: focal lengths must be positive, got fx = {fx}, fy = {fy}")
