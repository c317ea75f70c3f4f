"""The world's labels as the paper's evaluation reads them: frustum-void BEV truth, a visibility layer,
FV masks whose metadata says what they hold, and KITTI-360's own 2D semantics layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from letsmap.builtins.datasets.formats import (
    OCCLUDED,
    OUTSIDE,
    TRAIN_CLASSES,
    VISIBLE,
    bev_lookup_of_categories,
    read_bev_label,
    read_front_label,
    read_metadata,
    read_semantic_png,
    read_visibility,
    semantic_path,
)
from letsmap.builtins.datasets.synthetic import SyntheticConfig, build_synthetic
from letsmap.builtins.datasets.synthetic_world import SynthOptions
from letsmap.builtins.datasets.synthetic_world.classes import fv_to_bev_lookup
from letsmap.builtins.datasets.synthetic_world.options import BevOptions
from letsmap.builtins.datasets.synthetic_world.visibility import bev_visibility
from letsmap.builtins.datasets.synthetic_world.writer import dataset_roots
from tests.synthetic.camera import CAMERA_HEIGHT, FOCAL, HEIGHT, INTRINSICS, WIDTH

GRID = BevOptions(resolution=0.5, rows=60, cols=60)  # 30 m forward, +-15 m lateral


def _ground_depth(wall: float | None = None) -> np.ndarray:
    """z-depth of a level camera over flat ground (0 above the horizon), optionally a wall at z = ``wall``."""
    rows = np.arange(HEIGHT, dtype=np.float64)[:, None] - INTRINSICS[1, 2]
    depth = np.where(rows > 0, FOCAL * CAMERA_HEIGHT / np.maximum(rows, 1e-9), 0.0) * np.ones((1, WIDTH))
    if wall is not None:
        depth = np.where((depth == 0) | (depth > wall), wall, depth)
    return depth.astype(np.float32)


def _cell(x: float, z: float) -> tuple[int, int]:
    return int((GRID.z_max - z) / GRID.resolution), int((x - GRID.x_min) / GRID.resolution)


def test_open_ground_is_visible_inside_the_frustum_and_outside_beside_it() -> None:
    visibility = bev_visibility(_ground_depth(), INTRINSICS, GRID, CAMERA_HEIGHT)
    assert visibility[_cell(0.0, 20.0)] == VISIBLE
    assert visibility[_cell(-5.0, 10.0)] == VISIBLE
    # the horizontal field of view is +-53 deg (tan = 80 / 60): at z = 2 m, x = 10 m is far outside
    assert visibility[_cell(10.0, 2.0)] == OUTSIDE
    assert visibility[_cell(-10.0, 2.0)] == OUTSIDE
    assert not (visibility == OCCLUDED).any()


def test_cells_behind_a_wall_are_occluded_not_outside() -> None:
    visibility = bev_visibility(_ground_depth(wall=10.0), INTRINSICS, GRID, CAMERA_HEIGHT)
    assert visibility[_cell(0.0, 6.0)] == VISIBLE
    assert visibility[_cell(0.0, 20.0)] == OCCLUDED
    assert visibility[_cell(3.0, 25.0)] == OCCLUDED
    assert visibility[_cell(10.0, 2.0)] == OUTSIDE


def test_semantics_lookup_follows_the_metadata_categories() -> None:
    train_names = [name for name, _, _ in TRAIN_CLASSES]
    lookup = bev_lookup_of_categories(train_names)
    # the synthetic world's own FV -> BEV grouping is the same as the one read from the category names
    assert np.array_equal(lookup[:19], fv_to_bev_lookup()[:19])
    bev_names = ["road", "sidewalk", "building", "terrain", "person", "2-wheeler", "car", "truck"]
    assert list(bev_lookup_of_categories(bev_names)[:8]) == list(range(8))


def test_generated_labels_read_back_as_evaluated(tiny_dataset: tuple[Path, SynthOptions]) -> None:
    out, options = tiny_dataset
    root, bev_root = dataset_roots(out)
    front = read_metadata(bev_root, "front")
    assert front.meta["categories"] == [name for name, _, _ in TRAIN_CLASSES]
    ortho = read_metadata(bev_root, "ortho")
    outside_cells = 0
    for sample_id, record in ortho.images.items():
        visibility = read_visibility(bev_root, sample_id)
        bev = read_bev_label(bev_root, record)
        assert visibility.shape == bev.shape
        assert (bev[visibility == OUTSIDE] == 255).all()  # unlabelled outside the frustum
        outside_cells += int((visibility == OUTSIDE).sum())
        stored = read_front_label(bev_root, front.images[sample_id])
        assert stored[stored != 255].max() < len(TRAIN_CLASSES)  # train ids, as the metadata says
        sequence, frame = sample_id.split(";")
        semantics = read_semantic_png(semantic_path(root, sequence, "image_00", int(frame)))
        assert np.array_equal(semantics, stored)  # both layouts hold the same classes
    assert outside_cells > 0


@pytest.mark.slow
def test_the_dataset_returns_fv_classes_as_bev_classes_and_visibility(
    tiny_dataset: tuple[Path, SynthOptions], tmp_path: Path
) -> None:
    out, options = tiny_dataset
    _, bev_root = dataset_roots(out)
    config = SyntheticConfig(cache=tmp_path, world=options, cameras=["image_00"], timesteps=[0])
    sample = build_synthetic(config).window(next(iter(read_metadata(bev_root, "ortho").images)))
    stored = read_front_label(bev_root, read_metadata(bev_root, "front").images[sample.sample_id])
    expected = torch.from_numpy(fv_to_bev_lookup()[stored.clip(0, 255).astype(np.uint8)].astype(np.int64))
    assert torch.equal(sample.fv_semantics[0], expected)
    assert sample.bev_visibility is not None and sample.bev_visibility.shape == sample.bev.shape
