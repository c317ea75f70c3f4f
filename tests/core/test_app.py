"""The application API (letsmap.app): a recipe trained, evaluated and used for a BEV map through it alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import letsmap.app as app

TINY = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"


def test_every_exported_name_resolves() -> None:
    assert len(set(app.__all__)) == len(app.__all__) and all(hasattr(app, name) for name in app.__all__)


@pytest.mark.slow
def test_a_script_trains_evaluates_and_predicts_through_the_application_api(tmp_path: Path) -> None:
    plugins = app.load_plugins(autoload=False)
    overrides = [f'data.cache="{tmp_path / "world"}"']
    recipe = app.load_recipe(TINY, plugins.registry, overrides).recipe
    metrics = app.run_recipe(recipe, plugins, tmp_path / "run", show_progress=False)
    assert 0.0 <= metrics["finetune"]["miou"] <= 1.0
    final = tmp_path / "run" / "checkpoints" / "finetune" / "final.safetensors"
    rows = app.evaluate_checkpoint(recipe, final, plugins, tmp_path / "eval")
    assert rows[f"{recipe.name} (final.safetensors)"]["miou"] == pytest.approx(metrics["finetune"]["miou"])
    predictor = app.torch_predictor(final, plugins, "cpu")
    camera = predictor.camera
    image = np.zeros((3, camera.height, camera.width), dtype=np.float32)
    logits = predictor.bev_logits(image, camera.intrinsics)
    assert logits.ndim == 3 and np.isfinite(logits).all()
