"""The core names roles, not plugins: the BEV head is whichever head model.bev_head names; roles are an open set."""

from __future__ import annotations

import sys
from typing import Literal

import torch
from pydantic import BaseModel

from letsmap.api import PluginSpec, Provides, hookimpl, spec
from letsmap.engine.preflight import run_problems
from letsmap.model import build_model
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import apply_overrides, read_recipe_file, validate_recipe
from tests.engine.engine_fixtures import TINY_REAL

RENAMED = [
    'model.heads={ rgb = { kind = "rgb", hidden = 32 }, semantic = { kind = "bev", hidden = 32 } }',
    'model.bev_head="semantic"',
    'model.finetune_heads=["semantic"]',
    'stages.finetune.pretext=[{ kind = "bev_ce", head = "semantic" }]',
]


def _recipe(registry, *overrides: str):
    return validate_recipe(apply_overrides(read_recipe_file(TINY_REAL), list(overrides)), registry)


def test_predict_bev_reads_the_head_model_bev_head_names() -> None:
    registry = load_plugins(autoload=False).registry
    recipe = _recipe(registry, *RENAMED)
    assert run_problems(recipe, registry, build_model) == []
    model = build_model(recipe.model, registry).eval()
    assert model.default_trainable("finetune")[-1] == "heads.semantic"
    images, intrinsics = torch.rand(1, 3, 64, 96), torch.tensor([[[60.0, 0, 47.5], [0, 60.0, 31.5], [0, 0, 1]]])
    with torch.no_grad():
        predicted = model.predict_bev_of(images, intrinsics).logits
        voxels = model.forward_reference(images, intrinsics, wanted={"voxels"}).voxels
        assert torch.equal(predicted, model.heads["semantic"](voxels).logits)


def test_a_bev_head_that_is_no_bev_head_is_refused_naming_both() -> None:
    registry = load_plugins(autoload=False).registry
    problems = run_problems(_recipe(registry, 'model.bev_head="rgb"'), registry, build_model)
    assert any(p.startswith("model.bev_head reads model.heads.rgb as a 'bev' head") for p in problems), problems


class DepthHeadConfig(BaseModel):
    kind: Literal["depth_head"] = "depth_head"


@hookimpl
def letsmap_heads() -> list[PluginSpec]:
    build = lambda config: lambda inputs: torch.nn.Conv3d(inputs.channels, 1, 1)  # noqa: E731
    return [spec(DepthHeadConfig, build, "a head with a role of its own", provides=Provides(head_role="depth"))]


def test_a_plugin_declares_a_role_of_its_own() -> None:
    """A head role no built-in has ("depth") is accepted at loading, as a new truth would be."""
    registry = load_plugins(autoload=False, extra_modules=[sys.modules[__name__]]).registry
    assert registry.spec("head", "depth_head").provides.head_role == "depth"
