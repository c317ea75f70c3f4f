"""A tiny trained checkpoint (one step per stage of tests/engine/tiny_real.toml), shared by the deploy tests."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from letsmap.engine.runner import run_recipe
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe

TINY_RECIPE = Path(__file__).parents[1] / "engine" / "tiny_real.toml"
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """``--set`` overrides of the tiny recipe: its world cached in a temporary folder, a 21-frame validation
    town (20 windows of 2 timesteps: the 20-frame clip)."""
    return [f'data.cache="{tmp_path_factory.mktemp("tiny_world")}"', "data.world.frames=21"]


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory, tiny_world: list[str]) -> Path:
    """``final.safetensors`` of the finetuning stage of a tiny real-model run (one step per stage)."""
    root = tmp_path_factory.mktemp("tiny_run")
    plugins = load_plugins(autoload=False)
    recipe = load_recipe(TINY_RECIPE, plugins.registry, tiny_world).recipe
    run_recipe(recipe, plugins, root / "run", show_progress=False)
    return root / "run" / "checkpoints" / "finetune" / "final.safetensors"
