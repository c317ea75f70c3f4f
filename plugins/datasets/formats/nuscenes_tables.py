"""nuScenes JSON tables (``<root>/<version>/<table>.json``) indexed by token.

Quaternions in the tables are (w, x, y, z); ``pose_matrix`` turns a ``translation`` +
``rotation`` record (calibrated_sensor: sensor-to-ego, ego_pose: ego-to-world) into a 4x4.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from letsmap.api import DataFormatError, check_finite, check_intrinsics, require_dir, require_file

TABLES = ("scene", "sample", "sample_data", "calibrated_sensor", "ego_pose", "sensor")


def table_path(root: Path, version: str, name: str) -> Path:
    return root / version / f"{name}.json"


def read_table(root: Path, version: str, name: str) -> dict[str, dict[str, Any]]:
    """{token: record} of one table; each record must carry a ``token``."""
    require_dir(root / version, f"the nuScenes table folder {version}/ with {', '.join(TABLES)}.json")
    path = require_file(table_path(root, version, name), f"nuScenes table '{name}' (a JSON list of records)")
    try:
        records = json.loads(path.read_text())
        return {record["token"]: record for record in records}
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise DataFormatError(path, f"expected a JSON list of records with 'token' ({error!r})") from error


def write_table(root: Path, version: str, name: str, records: list[dict[str, Any]]) -> None:
    path = table_path(root, version, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(records, indent=1))


def quaternion_to_matrix(wxyz: list[float] | np.ndarray) -> np.ndarray:
    """Rotation ``[3, 3]`` float64 of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_matrix(record: dict[str, Any]) -> np.ndarray:
    """``[4, 4]`` float64 from a record with ``translation`` [3] and ``rotation`` (w, x, y, z)."""
    matrix = np.eye(4)
    matrix[:3, :3] = quaternion_to_matrix(record["rotation"])
    matrix[:3, 3] = record["translation"]
    return matrix


def check_pose_records(root: Path, version: str, name: str, records: dict[str, dict[str, Any]]) -> None:
    """Every record of a pose table (``ego_pose``, ``calibrated_sensor``): a finite translation [3] and a
    finite, non-zero quaternion [4]; cameras also a finite pinhole with fx, fy > 0. Errors name the token."""
    path = table_path(root, version, name)
    for token, record in records.items():
        where = f"record '{token}'"
        try:
            translation = np.asarray(record["translation"], dtype=np.float64).reshape(3)
            rotation = np.asarray(record["rotation"], dtype=np.float64).reshape(4)
            intrinsic = np.asarray(record.get("camera_intrinsic") or np.eye(3), dtype=np.float64).reshape(3, 3)
        except (KeyError, TypeError, ValueError) as error:
            raise DataFormatError(path, f"{where}: translation [3], rotation (w, x, y, z) expected ({error})") from None
        check_finite(path, f"{where} translation", translation)
        check_finite(path, f"{where} rotation", rotation)
        if np.linalg.norm(rotation) < 1e-6:
            raise DataFormatError(path, f"{where}: rotation quaternion is zero")
        check_intrinsics(path, f"{where} camera_intrinsic", intrinsic)
