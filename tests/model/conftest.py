"""Shared pieces of the model tests: the built-in registry, tiny model sections, the street batch."""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from letsmap.data.batch import Batch
from letsmap.plugins import load_plugins
from letsmap.recipe import recipe_model
from letsmap.registry import Registry

sys.path.insert(0, str(Path(__file__).parent))
from scene import street_batch  # noqa: E402

# A tiny model: resnet "tiny" (multiple of 32 px), 16 x 8 x 16 voxels of 1 m, short rays.
TINY_MODEL: dict[str, Any] = {
    "backbone": {"kind": "resnet", "variant": "tiny", "frozen": True},
    "geometric": {
        "adapter": {"kind": "bifpn", "width": 16, "repeats": 1},
        "field": {"kind": "density", "hidden": 32, "near": 1.0, "far": 40.0, "samples_per_ray": 24},
    },
    "semantic": {"adapter": {"kind": "masked_conv", "width": 16}},
    "lifting": {"kind": "uniform"},
    "voxel_grid": {"x_range": [-8.0, 8.0], "y_range": [-6.0, 2.0], "z_range": [0.0, 16.0], "voxel_size": 1.0},
    "heads": {"rgb": {"kind": "rgb", "hidden": 32}, "bev": {"kind": "bev", "hidden": 32}},
}


@pytest.fixture(scope="session")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


def model_section(registry: Registry, **changes: Any) -> BaseModel:
    """The validated ``model`` section of a recipe: TINY_MODEL with top-level keys replaced."""
    data = copy.deepcopy(TINY_MODEL)
    data.update(changes)
    model_recipe = recipe_model(registry).model_fields["model"].annotation
    return model_recipe.model_validate(data)


def pretext_config(registry: Registry, data: dict[str, Any]) -> BaseModel:
    """A validated pretext config, through the same union a recipe stage uses."""
    return registry.spec("pretext", data["kind"]).config.model_validate(data)


@pytest.fixture(scope="session")
def street() -> Batch:
    return street_batch()
