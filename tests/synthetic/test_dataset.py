"""Done-criteria of the synthetic world, checked on files read back from disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from letsmap.builtins.datasets.formats import (
    kitti360_layout as layout,
)
from letsmap.builtins.datasets.formats import (
    percentage_split_path,
    read_bev_label,
    read_depth_png,
    read_front_label,
    read_image_map,
    read_metadata,
    read_poses,
    read_rgb,
    read_split,
    split_path,
    write_poses,
)
from letsmap.builtins.datasets.synthetic_world import SynthOptions, write_preview
from letsmap.builtins.datasets.synthetic_world.classes import BEV_ROAD, ROAD
from letsmap.builtins.datasets.synthetic_world.writer import dataset_roots, generate_dataset, sequence_name
from tests.synthetic.photometric import cam_to_world, warp_error
from tests.synthetic.tiny_world import tiny_options

SEQ = sequence_name(0)
TinyDataset = tuple[Path, SynthOptions]  # the session fixture: (output folder, its options)


@pytest.mark.slow
def test_temporal_warp_of_image_00_is_photometrically_consistent(tiny_dataset: TinyDataset) -> None:
    out, options = tiny_dataset
    root, _ = dataset_roots(out)
    for frame in range(options.frames - 1):
        error, used = warp_error(root, SEQ, ("image_00", frame), ("image_00", frame + 1))
        assert used > 0.2, f"frame {frame}: only {used:.2f} of the pixels were compared"
        assert error < 0.03, f"frame {frame}: mean photometric error {error:.4f}"


def test_stereo_warp_is_photometrically_consistent(tiny_dataset: TinyDataset) -> None:
    out, options = tiny_dataset
    root, _ = dataset_roots(out)
    for frame in range(options.frames):
        error, used = warp_error(root, SEQ, ("image_00", frame), ("image_01", frame))
        assert used > 0.3
        assert error < 0.03, f"frame {frame}: stereo photometric error {error:.4f}"


def test_warp_check_detects_a_wrong_pose(tiny_dataset: TinyDataset, tmp_path: Path) -> None:
    """The consistency check has teeth: a 0.5 m error in poses.txt makes it fail."""
    out, _ = tiny_dataset
    root, _ = dataset_roots(out)
    copy = tmp_path / "kitti360"
    for source in [layout.calibration_dir(root), root / "data_2d_raw" / SEQ, root / "data_depth" / SEQ]:
        target = copy / source.relative_to(root)
        for path in source.rglob("*"):
            if path.is_file():
                (target / path.relative_to(source)).parent.mkdir(parents=True, exist_ok=True)
                (target / path.relative_to(source)).write_bytes(path.read_bytes())
    poses = read_poses(layout.poses_path(root, SEQ))
    poses[1] = poses[1].copy()
    poses[1][:3, 3] += poses[1][:3, 1] * 0.5  # shift frame 1 sideways by 0.5 m
    write_poses(layout.poses_path(copy, SEQ), poses)
    good, _ = warp_error(root, SEQ, ("image_00", 0), ("image_00", 1))
    bad, _ = warp_error(copy, SEQ, ("image_00", 0), ("image_00", 1))
    assert bad > 2 * good


def test_fv_road_pixels_land_on_bev_road(tiny_dataset: TinyDataset) -> None:
    out, options = tiny_dataset
    root, bev_root = dataset_roots(out)
    ortho, front = read_metadata(bev_root, "ortho"), read_metadata(bev_root, "front")
    bev_options = options.bev
    hits = total = 0
    for frame in range(options.frames):
        sample_id = layout.sample_id_of(SEQ, frame)
        fv = read_front_label(bev_root, front.images[sample_id])
        bev = read_bev_label(bev_root, ortho.images[sample_id])
        depth = read_depth_png(layout.depth_path(root, SEQ, "image_00", frame)).astype(np.float64)
        intrinsics, _ = cam_to_world(root, SEQ, "image_00", frame)
        v, u = np.nonzero((fv == ROAD) & (depth > 0))
        z = depth[v, u]
        x = (u - intrinsics[0, 2]) / intrinsics[0, 0] * z
        rows = np.floor((bev_options.z_max - z) / bev_options.resolution).astype(int)
        cols = np.floor((x - bev_options.x_min) / bev_options.resolution).astype(int)
        inside = (rows >= 0) & (rows < bev_options.rows) & (cols >= 0) & (cols < bev_options.cols)
        hits += int((bev[rows[inside], cols[inside]] == BEV_ROAD).sum())
        total += int(inside.sum())
    assert total > 500
    assert hits / total >= 0.95, f"only {hits / total:.3f} of FV road pixels fall on BEV road"


def test_layout_splits_and_metadata(tiny_dataset: TinyDataset) -> None:
    out, options = tiny_dataset
    root, bev_root = dataset_roots(out)
    train, val = read_split(split_path(bev_root, "train")), read_split(split_path(bev_root, "val"))
    assert train == [layout.sample_id_of(SEQ, f) for f in range(options.frames)]
    assert val == [layout.sample_id_of(sequence_name(1), f) for f in range(options.frames)]
    assert read_split(split_path(bev_root, "train_all")) == train + val
    one = read_split(percentage_split_path(bev_root, 1.0))
    assert len(one) == 1 and set(one) <= set(train)
    assert read_split(percentage_split_path(bev_root, 100.0)) == train
    ortho = read_metadata(bev_root, "ortho")
    assert set(ortho.images) == set(train + val)
    image_map = read_image_map(bev_root / "img" / "front.json")
    assert (root / image_map[train[0]]).is_file()
    for camera in ("image_00", "image_01", "image_02", "image_03"):
        assert layout.image_path(root, SEQ, camera, 0, rectified=True).is_file()
        assert layout.depth_path(root, SEQ, camera, 0).is_file()


def _file_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_same_seed_gives_identical_bytes_whatever_the_workers(tiny_dataset: TinyDataset, tmp_path: Path) -> None:
    out, options = tiny_dataset
    again = tmp_path / "again"
    generate_dataset(again, options.model_copy(update={"workers": 2}))
    first, second = _file_bytes(out), _file_bytes(again)
    assert first.keys() == second.keys()
    different = [name for name in first if first[name] != second[name]]
    assert not different, f"{len(different)} files differ, e.g. {different[:3]}"


@pytest.mark.slow
def test_different_seed_gives_a_different_town(tiny_dataset: TinyDataset, tmp_path: Path) -> None:
    out, options = tiny_dataset
    other = tmp_path / "other"
    generate_dataset(other, tiny_options(seed=options.seed + 1, sequences=1, frames=2))
    root, other_root = dataset_roots(out)[0], dataset_roots(other)[0]
    poses_a = read_poses(layout.poses_path(root, SEQ))
    poses_b = read_poses(layout.poses_path(other_root, SEQ))
    assert not np.allclose(poses_a[0], poses_b[0])
    image = layout.image_path(root, SEQ, "image_00", 0, rectified=True)
    assert image.read_bytes() != layout.image_path(other_root, SEQ, "image_00", 0, rectified=True).read_bytes()


@pytest.mark.slow
def test_preview_mosaic_shows_cameras_depths_and_bev(tiny_dataset: TinyDataset, tmp_path: Path) -> None:
    out, options = tiny_dataset
    png = tmp_path / "preview.png"
    write_preview(out, png, timesteps=2, stride=2)
    mosaic = read_rgb(png)
    band = 2 * options.height  # cameras over their depths
    bev_width = round(options.bev.cols * band / options.bev.rows)
    assert mosaic.shape == (2 * band, 4 * options.width + 4 + bev_width, 3)
    assert len(np.unique(mosaic.reshape(-1, 3), axis=0)) > 100  # a picture, not a blank
