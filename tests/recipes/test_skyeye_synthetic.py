"""recipes/synthetic/skyeye.toml end to end through the CLI on a tiny synthetic world: one step per stage.

The world writes camera 0's FV classes of every frame (data_2d_semantics) and the SkyEye pretraining reads them
for each frame of its window; the pseudo-label stage votes them with depth into BEV cells; the finetuning starts
from its checkpoint and is evaluated."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from letsmap.cli import app
from tests.recipes.recipe_files import RECIPES

RECIPE = RECIPES / "synthetic" / "skyeye.toml"
TINY = [
    'data.world={ seed = 3, sequences = 2, frames = 9, height = 64, width = 96, blocks = 3, val_sequences = 1, '
    "bev = { resolution = 1.0, rows = 16, cols = 16 } }",
    "model.voxel_grid={ x_range = [-8.0, 8.0], y_range = [-5.0, 3.0], z_range = [0.0, 16.0], voxel_size = 1.0 }",
    *(f"stages.{s}.{key}=1" for s in (0, 1, 2) for key in ("steps", "batch_size")),
]


@pytest.mark.slow
def test_the_synthetic_skyeye_recipe_pretrains_on_fv_semantics_and_finetunes(tmp_path: Path) -> None:
    sets = [f'data.cache="{tmp_path / "cache"}"', *TINY]
    result = CliRunner().invoke(app, ["--no-plugins", "recipe", "run", str(RECIPE), *(f"--set={s}" for s in sets),
                                      "--out", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    pretrain = next(r for r in records if r.get("stage") == "pretrain" and "loss/skyeye_fv" in r)
    for t in range(4):  # frames 0, 2, 4, 6 of camera 0, each with FV truth from the world
        assert 0.0 < pretrain[f"skyeye_fv/fv_t{t}_labelled"] <= 1.0 and pretrain[f"skyeye_fv/fv_t{t}"] > 0.0
    pseudo = next(r for r in records if r.get("stage") == "pseudo_bev" and "loss/skyeye_pseudo_bev" in r)
    assert 0.0 < pseudo["skyeye_pseudo_bev/pseudo_bev_labelled"] < 1.0  # FV classes + depth voted into BEV cells
    assert {r["stage"] for r in records if r.get("event") == "init_from"} == {"pseudo_bev", "finetune"}
    assert any(r.get("stage") == "finetune" and r.get("event") == "eval" and "miou" in r for r in records)
