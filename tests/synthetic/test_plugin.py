"""The synthetic dataset plugin: generates once into a hash-keyed cache, reads it as KITTI-360."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from letsmap.builtins.datasets.formats import kitti360_layout as layout
from letsmap.builtins.datasets.synthetic import SyntheticConfig, build_synthetic, letsmap_datasets, options_hash
from letsmap.builtins.datasets.synthetic_world.writer import sequence_name
from tests.synthetic.tiny_world import tiny_options


@pytest.mark.slow
def test_factory_generates_once_and_returns_windows(tmp_path: Path) -> None:
    world = tiny_options(frames=5)
    config = SyntheticConfig(cache=tmp_path, world=world, timesteps=[0, 1], depth=True)
    source = build_synthetic(config)
    folder = tmp_path / options_hash(world)
    assert folder.is_dir() and not list(tmp_path.glob("*.partial-*"))
    assert source.ids("train")[0] == layout.sample_id_of(sequence_name(0), 0)
    assert all(source.group(i) == sequence_name(1) for i in source.ids("val"))
    sample = source.window(source.ids("train")[0])
    assert sample.images.shape == (2, 3, 3, world.height, world.width)
    assert sample.depth is not None and sample.depth.shape == (2, 3, world.height, world.width)
    assert sample.bev is not None and sample.bev.shape == (world.bev.rows, world.bev.cols)
    assert sample.ego_poses.dtype == torch.float64
    stamp = (folder / "synth_options.json").stat().st_mtime_ns
    build_synthetic(config.model_copy(update={"world": world.model_copy(update={"workers": 2})}))
    assert (folder / "synth_options.json").stat().st_mtime_ns == stamp  # cached: not regenerated


def test_hash_follows_the_options_that_change_files() -> None:
    world = tiny_options()
    assert options_hash(world) == options_hash(world.model_copy(update={"workers": 2}))
    assert options_hash(world) != options_hash(world.model_copy(update={"seed": world.seed + 1}))


def test_spec_is_registered_under_synthetic() -> None:
    (spec,) = letsmap_datasets()
    assert spec.kind == "synthetic" and spec.config is SyntheticConfig and spec.factory is build_synthetic
