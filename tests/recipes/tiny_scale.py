"""The one set of overrides that shrinks a paper recipe to a tiny scale, and the fixture trees it points at.

Only sizes and paths change: each backbone becomes the ``tiny`` variant of its own kind (no checkpoint),
images 224x224 (the smallest size divisible by 14 and 32, hence by every mask patch the paper recipes use:
14, 28, 32, 56), a 4 x 2 x 4 voxel grid of 2 m with the fixture labels cropped and scaled to its extent,
few rays and ray samples, and data roots at small trees written in the real KITTI-360 / nuScenes layouts by
the data tests' fixture writers. Pathways, liftings, heads, pretext kinds, cameras and the window stay as the
recipe has them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tests.data.kitti360_tree import write_tree
from tests.data.test_nuscenes import _write_fixture as write_nuscenes_tree

TINY_IMAGE = (224, 224)
TINY_GRID = {"x_range": [-4.0, 4.0], "y_range": [-2.0, 2.0], "z_range": [0.0, 8.0], "voxel_size": 2.0}
TINY_LABELS = {  # the fixture rasters (stored 5 x 6 and 3 x 4 px) cropped and scaled to TINY_GRID's 8 x 8 m
    "kitti360": {"resolution": 2.0, "crop": [4, 4]},
    "nuscenes": {"resolution": 8 / 3, "crop": [3, 3]},
}
TINY_RAY_SAMPLES = 8
TINY_PHOTOMETRIC_PATCHES = 2
NUSCENES_VERSION = "v1.0-mini"  # the fixture's table folder


@dataclass(frozen=True)
class FixtureRoots:
    """Data roots of the tiny trees, per dataset kind: (raw root, BEV label root)."""

    kitti360: tuple[Path, Path]
    nuscenes: tuple[Path, Path]


def write_fixture_trees(base: Path) -> FixtureRoots:
    kitti = write_tree(base / "kitti360", frames=range(0, 16))  # a window of 4 with side cameras 10 frames later
    nuscenes_root, nuscenes_bev = base / "nuscenes" / "raw", base / "nuscenes" / "bev"
    write_nuscenes_tree(nuscenes_root, nuscenes_bev)
    return FixtureRoots(kitti360=(kitti.root, kitti.bev_root), nuscenes=(nuscenes_root, nuscenes_bev))


def _value(value: Any) -> str:
    """A ``--set`` value: JSON strings, numbers and arrays of them are TOML too."""
    return json.dumps(value if not isinstance(value, Path) else str(value))


def _table(values: dict[str, Any]) -> str:
    return "{ " + ", ".join(f"{key} = {_value(value)}" for key, value in values.items()) + " }"


def tiny_overrides(raw: dict[str, Any], roots: FixtureRoots) -> list[str]:
    """``--set`` overrides that shrink the resolved recipe ``raw`` (see the module docstring)."""
    kind = raw["data"]["kind"]
    root, bev_root = getattr(roots, kind)
    overrides = [f"data.root={_value(root)}", f"data.bev_root={_value(bev_root)}"]
    overrides.append(f"data.image_size={_value(TINY_IMAGE)}")
    overrides.append(f"data.bev={_table(TINY_LABELS[kind])}")
    if kind == "nuscenes":
        overrides.append(f"data.version={_value(NUSCENES_VERSION)}")
    model = raw["model"]
    overrides.append(f"model.backbone={_table({'kind': model['backbone']['kind'], 'variant': 'tiny'})}")
    overrides.append(f"model.voxel_grid={_table(TINY_GRID)}")
    if model.get("geometric") is not None:
        overrides.append(f"model.geometric.field.samples_per_ray={TINY_RAY_SAMPLES}")
    for s, stage in enumerate(raw["stages"]):
        for p, pretext in enumerate(stage["pretext"]):
            if pretext["kind"] == "photometric":
                overrides.append(f"stages.{s}.pretext.{p}.num_patches={TINY_PHOTOMETRIC_PATCHES}")
    return overrides


def one_step_overrides(raw: dict[str, Any]) -> list[str]:
    """On top of ``tiny_overrides``: every stage trains one step on a batch of one (for real runs)."""
    return [f"stages.{s}.{key}=1" for s in range(len(raw["stages"])) for key in ("steps", "batch_size")]
