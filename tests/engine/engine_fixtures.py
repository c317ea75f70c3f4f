"""Shared helpers of the engine tests: toy plugins and recipes, weights read, the tiny real recipe in a process."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from letsmap.engine.checkpoint import load_checkpoint
from letsmap.plugin_manager import LoadedPlugins, load_plugins
from letsmap.recipe import apply_overrides, validate_recipe
from tests.engine import toy_engine


def toy_plugins() -> LoadedPlugins:
    return load_plugins(autoload=False, extra_modules=[toy_engine])


def toy_recipe(plugins: LoadedPlugins, *overrides: str) -> Any:
    return validate_recipe(apply_overrides(toy_engine.toy_recipe(), list(overrides)), plugins.registry)


def final_weights(out: Path, stage: str = "finetune") -> dict[str, torch.Tensor]:
    return load_checkpoint(out / "checkpoints" / stage / "final.safetensors").model


def max_difference(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


TINY_REAL = Path(__file__).parent / "tiny_real.toml"


def tiny_real_run(cache: Path, *options: str) -> list[str]:
    """CLI arguments running the tiny real recipe (letsmap.model, built-in plugins), its world cached in ``cache``."""
    return ["--no-plugins", "recipe", "run", str(TINY_REAL), f'--set=data.cache="{cache}"', *options]


def letsmap_process(arguments: list[str], cwd: Path) -> subprocess.Popen[str]:
    """``python -m letsmap.cli ARGUMENTS`` in a process of its own, one thread, output captured."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    command = [sys.executable, "-m", "letsmap.cli", *arguments]
    return subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for(condition: Callable[[], bool], process: subprocess.Popen[str], timeout: float = 120.0) -> None:
    """Poll ``condition`` until it holds; fail with the process's output if it ends or time runs out first."""
    deadline = time.monotonic() + timeout
    while not condition():
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            output, _ = process.communicate()
            raise AssertionError(f"condition not reached (exit {process.returncode}):\n{output}")
        time.sleep(0.02)
