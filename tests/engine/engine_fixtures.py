"""Shared helpers of the engine tests: the toy plugins loaded, toy recipes validated, weights read."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import toy_engine

from letsmap.engine.checkpoint import load_checkpoint
from letsmap.plugins import LoadedPlugins, load_plugins
from letsmap.recipe import apply_overrides, validate_recipe


def toy_plugins() -> LoadedPlugins:
    return load_plugins(autoload=False, extra_modules=[toy_engine])


def toy_recipe(plugins: LoadedPlugins, *overrides: str) -> Any:
    return validate_recipe(apply_overrides(toy_engine.toy_recipe(), list(overrides)), plugins.registry)


def final_weights(out: Path, stage: str = "finetune") -> dict[str, torch.Tensor]:
    return load_checkpoint(out / "checkpoints" / stage / "final.safetensors").model


def max_difference(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)
