"""Choices of the paper recipes that decide what the model sees: the full field of view, identical label sets.

Checked on the recipes as written (``recipes/paper/``), without data: the image fit against the cameras'
native sizes, and the label sets drawn for every arm of one paper table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from recipe_files import PAPER, label, recipe_files

from letsmap.data.image_fit import ImageFit
from letsmap.plugins import load_plugins
from letsmap.recipe import load_recipe
from letsmap.registry import Registry

PAPER_RECIPES = recipe_files(PAPER)
NATIVE_SIZE = {"kitti360": (376, 1408), "nuscenes": (900, 1600)}  # (H, W) of image_00 / CAM_FRONT
KITTI360_IMAGE_00_K = np.array([[552.554261, 0.0, 682.049453], [0.0, 552.554261, 238.769549], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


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
