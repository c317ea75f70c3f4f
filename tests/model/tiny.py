"""The tiny model recipe of the model tests and helpers that validate sections like a recipe does."""

from __future__ import annotations

import copy
from typing import Any

from pydantic import BaseModel

from letsmap.recipe import recipe_model
from letsmap.registry import Registry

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


def model_section(registry: Registry, **changes: Any) -> BaseModel:
    """The validated ``model`` section of a recipe: TINY_MODEL with top-level keys replaced."""
    data = copy.deepcopy(TINY_MODEL)
    data.update(changes)
    model_recipe = recipe_model(registry).model_fields["model"].annotation
    return model_recipe.model_validate(data)


def pretext_config(registry: Registry, data: dict[str, Any]) -> BaseModel:
    """A validated pretext config, through the same union a recipe stage uses."""
    return registry.spec("pretext", data["kind"]).config.model_validate(data)
