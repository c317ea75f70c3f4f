"""The example third-party backbone, installed for real: it validates, passes the kit and runs end to end.

``examples/letsmap-example-backbone`` is written from CONTRIBUTING.md and ``letsmap.api`` alone. Installed
with pip, its kind ``small_cnn`` passes ``recipe validate``, its own tests (the conformance kit), one
pretraining and one finetuning step of the engine's tiny real recipe, ``predict_bev`` and the ONNX export.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from letsmap.deploy.predictor import torch_predictor
from letsmap.engine.preflight import run_problems
from letsmap.engine.runner import run_recipe
from letsmap.model import build_model
from letsmap.plugin_manager import LoadedPlugins, load_plugins
from letsmap.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "letsmap-example-backbone"
TINY_REAL = ROOT / "tests" / "engine" / "tiny_real.toml"
DISTRIBUTION = "letsmap-example-backbone"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """pip-install the example package into a folder of its own, for real."""
    target = tmp_path_factory.mktemp("site")
    result = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(EXAMPLE)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return target


@pytest.fixture(scope="module")
def plugins(site: Path) -> LoadedPlugins:
    """The environment's plugins with the installed example on the path: found through its entry point."""
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(site))
        patch.delenv("LETSMAP_DISABLE_PLUGIN_AUTOLOAD", raising=False)
        loaded = load_plugins(autoload=True)
    return loaded


@pytest.fixture(scope="module")
def recipe_args(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    cache = tmp_path_factory.mktemp("tiny-world")
    return [f'data.cache="{cache}"', 'model.backbone={kind = "small_cnn", variant = "tiny"}']


@pytest.fixture(scope="module")
def finetuned(plugins: LoadedPlugins, recipe_args: list[str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One pretraining step (photometric + T-MAE: the masked pass) and one finetuning step on the example."""
    recipe = load_recipe(TINY_REAL, plugins.registry, recipe_args).recipe
    out = tmp_path_factory.mktemp("run") / "run"
    torch.manual_seed(0)
    run_recipe(recipe, plugins, out, show_progress=False)
    return out / "checkpoints" / "finetune" / "final.safetensors"


@pytest.mark.slow
def test_the_installed_kind_is_registered_by_its_distribution_and_validates(
    plugins: LoadedPlugins, recipe_args: list[str]
) -> None:
    assert plugins.registry.get("backbone", "small_cnn").provider == DISTRIBUTION
    recipe = load_recipe(TINY_REAL, plugins.registry, recipe_args).recipe
    assert recipe.model.backbone.kind == "small_cnn"
    assert run_problems(recipe, plugins.registry, build_model) == []


@pytest.mark.slow
def test_the_example_passes_the_conformance_kit(site: Path, tmp_path: Path) -> None:
    """Its own tests (every path the model takes, per ``letsmap.testing``), against the installed package."""
    path = os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path}
    env.pop("LETSMAP_DISABLE_PLUGIN_AUTOLOAD", None)
    command = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", str(EXAMPLE / "tests")]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "10 passed" in result.stdout and "skipped" not in result.stdout and "failed" not in result.stdout


@pytest.mark.slow
def test_it_pretrains_finetunes_and_predicts_bev(finetuned: Path, plugins: LoadedPlugins) -> None:
    predictor = torch_predictor(finetuned, plugins, "cpu")
    assert type(predictor.model.backbone).__name__ == "SmallCnnBackbone"
    image = np.random.default_rng(0).random((3, predictor.camera.height, predictor.camera.width), dtype=np.float32)
    logits = predictor.bev_logits(image, predictor.camera.intrinsics)
    assert logits.shape == (8, 16, 16) and np.isfinite(logits).all()  # 8 classes over the tiny grid's 16 x 16


@pytest.mark.slow
def test_it_exports_to_onnx_matching_pytorch(finetuned: Path, plugins: LoadedPlugins, tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from letsmap.deploy.onnx_export import export_onnx

    report = export_onnx(finetuned, tmp_path / "model.onnx", plugins)
    assert report.parity.max_abs_difference <= 1e-4 and report.parity.argmax_agreement >= 0.999
    assert report.path.is_file()
