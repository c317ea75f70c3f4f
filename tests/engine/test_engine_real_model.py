"""The real model (letsmap.model + built-in plugins) on a tiny synthetic recipe, through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands.context import set_autoload

RECIPE = Path(__file__).parent / "tiny_real.toml"


@pytest.mark.slow
def test_tiny_real_recipe_trains_evaluates_and_infers(tmp_path: Path) -> None:
    set_autoload(False)
    runner = CliRunner()
    out = tmp_path / "run"
    cache = f'--set=data.cache="{tmp_path / "cache"}"'
    result = runner.invoke(cli.app, ["recipe", "run", str(RECIPE), cache, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "checkpoints" / "finetune" / "final.safetensors").is_file()
    assert 0.0 <= json.loads((out / "eval" / "finetune.json").read_text())["finetune @ step 1"]["miou"] <= 1.0

    again = runner.invoke(cli.app, ["recipe", "run", str(RECIPE), cache, "--out", str(out)])
    assert again.exit_code == 1 and "--resume" in again.output  # an existing run is never clobbered

    final = out / "checkpoints" / "finetune" / "final.safetensors"
    image = tmp_path / "front.png"
    cv2.imwrite(str(image), np.random.default_rng(0).integers(0, 255, (100, 250, 3), dtype=np.uint8))
    inferred = runner.invoke(cli.app, ["infer", "--checkpoint", str(final), str(image), "--out", str(tmp_path / "bev")])
    assert inferred.exit_code == 0, inferred.output
    classes = np.load(tmp_path / "bev" / "front_bev.npy")
    assert classes.shape == (16, 16) and classes.max() < 8
    assert cv2.imread(str(tmp_path / "bev" / "front_bev.png")) is not None

    evaluated = runner.invoke(cli.app, ["eval", str(RECIPE), cache, "--checkpoint", str(final)])
    assert evaluated.exit_code == 0, evaluated.output
    assert "| Road | Side. |" in evaluated.output and (final.parent / "eval_finetune.md").is_file()
    assert "Unseen labels" in evaluated.output  # labelled BEV cells outside camera 0's view, in %
    rows = json.loads((final.parent / "eval_finetune.json").read_text())
    assert 0.0 <= rows["tiny-real (final.safetensors)"]["bev/unseen"] <= 1.0
