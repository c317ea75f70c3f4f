"""Choices of the paper recipes that decide what the model sees: the full field of view, identical label sets.

Checked on the recipes as written (``recipes/paper/``), without data: the image fit against the cameras'
native sizes, and the label sets drawn for every arm of one paper table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from letsmap.data.image_fit import ImageFit
from letsmap.engine.batches import stage_source, stage_train_ids, stage_val_ids
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe
from letsmap.registry import Registry
from tests.recipes.recipe_files import PAPER, label, recipe_files
from tests.recipes.tiny_scale import TINY_LABELS, FixtureRoots, write_fixture_trees

PAPER_RECIPES = recipe_files(PAPER)
NATIVE_SIZE = {"kitti360": (376, 1408), "nuscenes": (900, 1600)}  # (H, W) of image_00 / CAM_FRONT
KITTI360_IMAGE_00_K = np.array([[552.554261, 0.0, 682.049453], [0.0, 552.554261, 238.769549], [0.0, 0.0, 1.0]])


KITTI360 = PAPER / "kitti360"
TABLES = {  # the arms of one paper table, each finetuned on label sets of the same fractions and set indices
    "Tab. 3": [KITTI360 / "finetune.toml", KITTI360 / "no_pretraining.toml", KITTI360 / "baselines" / "pobev.toml",
               KITTI360 / "baselines" / "skyeye_finetune.toml"],
    "Tab. 4": [KITTI360 / "no_pretraining.toml", KITTI360 / "ablations" / "geometric_only.toml",
               KITTI360 / "ablations" / "pipeline.toml"],  # L1 (t0, image_00), L2 and L3 (window 4, 3 cameras)
}
FRACTIONS = (0.01, 0.05, 0.1, 0.5, 1.0)  # labels.sweep.toml's grid
SET_INDICES = (0, 1, 2)


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


@pytest.fixture(scope="module")
def roots(tmp_path_factory: pytest.TempPathFactory) -> FixtureRoots:
    return write_fixture_trees(tmp_path_factory.mktemp("paper-labels"))


def horizontal_fov_deg(intrinsics: np.ndarray, width: int) -> tuple[float, float]:
    """(left, right) half-angles of an image's columns [-0.5, W - 0.5], degrees."""
    fx, cx = intrinsics[0, 0], intrinsics[0, 2]
    return math.degrees(math.atan((cx + 0.5) / fx)), math.degrees(math.atan((width - 0.5 - cx) / fx))


@pytest.mark.parametrize("path", PAPER_RECIPES, ids=label)
def test_paper_recipes_keep_the_whole_field_of_view(path: Path, registry: Registry) -> None:
    data = load_recipe(path, registry).recipe.data
    fit = ImageFit.plan(NATIVE_SIZE[data.kind], tuple(data.image_size), data.fit)
    assert (fit.top, fit.left, fit.resized) == (0, 0, fit.target), f"{path.name}: fit '{data.fit}' crops the image"
    if data.kind == "kitti360":  # image_00 spans -51.0 / +52.7 deg; cover_crop would keep -44.4 / +46.7 deg
        left, right = horizontal_fov_deg(fit.intrinsics(KITTI360_IMAGE_00_K), data.image_size[1])
        assert left == pytest.approx(51.0, abs=0.05) and right == pytest.approx(52.7, abs=0.05)


@pytest.mark.parametrize("table", sorted(TABLES))
def test_every_arm_of_a_table_trains_and_validates_on_the_same_frames(
    table: str, registry: Registry, roots: FixtureRoots
) -> None:
    root, bev_root = roots.kitti360
    crop = TINY_LABELS["kitti360"]  # the fixture's small rasters, not SkyEye's 768 x 704 px crop
    data = [f"data.root={str(root)!r}", f"data.bev_root={str(bev_root)!r}", "data.image_size=[32, 96]"]
    data.append(f"data.bev={{ resolution = {crop['resolution']}, crop = {crop['crop']} }}")
    drawn: dict[tuple[float, int], set[tuple[tuple[str, ...], tuple[str, ...]]]] = {}
    for path in TABLES[table]:
        recipe = load_recipe(path, registry, data).recipe
        source = registry.build("dataset", recipe.data)
        index = next(i for i, s in enumerate(recipe.stages) if s.mode == "finetune")
        for fraction in FRACTIONS:
            for set_index in SET_INDICES:
                labels = recipe.stages[index].labels.model_copy(update={"fraction": fraction, "set_index": set_index})
                stage = recipe.stages[index].model_copy(update={"labels": labels})
                frames = stage_source(source, stage)
                train = tuple(stage_train_ids(frames, stage)[0])
                drawn.setdefault((fraction, set_index), set()).add((train, tuple(stage_val_ids(frames, stage))))
    for (fraction, set_index), sets in drawn.items():
        assert len(sets) == 1, f"{table}: the arms draw different frames at {fraction:.0%}, set {set_index}"
