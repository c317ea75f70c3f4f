"""``letsmap experiment run`` over the engine's tiny real recipe: two seeds, one table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from letsmap.cli import app

TINY_RECIPE = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"


@pytest.mark.slow
def test_sweep_trains_each_seed_and_tabulates(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'name = "tiny"\nbase = "{TINY_RECIPE}"\nseeds = [0, 1]\n'
        f'set = [\'data.cache="{cache}"\']\n'
        '[grid]\n"stages.1.optimizer.lr" = [0.01]\n'
    )
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["experiment", "run", str(sweep), "--out", str(out)])
    assert result.exit_code == 0, result.output
    records = [json.loads((out / "lr=0.01" / f"seed{s}" / "result.json").read_text()) for s in (0, 1)]
    assert all(0.0 <= r["metrics"]["miou"] <= 1.0 for r in records)
    assert records[0]["overrides"][-1] == "seed=0" and records[1]["overrides"][-1] == "seed=1"
    table = (out / "results.md").read_text()
    assert "| lr=0.01 | 2 |" in table
    rerun = CliRunner().invoke(app, ["experiment", "run", str(sweep), "--out", str(out)])
    assert rerun.exit_code == 0 and rerun.output.count("skipped") == 2


def _sweep(tmp_path: Path, grid: str, name: str = "tiny.sweep.toml") -> Path:
    sweep = tmp_path / name
    sweep.write_text(f'name = "tiny"\nbase = "{TINY_RECIPE}"\nseeds = [0, 1]\n[grid]\n{grid}\n')
    return sweep


def test_experiment_validate_checks_every_planned_run_and_trains_nothing(tmp_path: Path) -> None:
    good = _sweep(tmp_path, '"stages.1.optimizer.lr" = [0.01, 0.1]')
    command = ["--no-plugins", "experiment", "validate"]
    result = CliRunner().invoke(app, [*command, str(good), "--out", str(tmp_path / "o")])
    assert result.exit_code == 0 and f"{good}: ok (4 runs)" in result.output, result.output
    bad = _sweep(tmp_path, '"stages.1.optimizer.lr" = [0.01, -1.0]', "bad.sweep.toml")
    result = CliRunner().invoke(app, [*command, str(bad), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "lr=-1.0 seed 0:" in result.output and "lr=-1.0 seed 1:" in result.output and "lr=0.01" not in result.output
    assert not (tmp_path / "o").exists()


def test_recipe_validate_takes_sweep_files_beside_recipes(tmp_path: Path) -> None:
    sweep = _sweep(tmp_path, '"stages.1.optimizer.lr" = [0.01]')
    result = CliRunner().invoke(app, ["--no-plugins", "recipe", "validate", str(sweep), str(TINY_RECIPE)])
    assert result.exit_code == 0, result.output
    assert f"{sweep}: ok (a sweep of 2 runs)" in result.output and f"{TINY_RECIPE}: ok" in result.output
    refused = CliRunner().invoke(app, ["--no-plugins", "recipe", "validate", str(sweep), "--set", "seed=3"])
    assert refused.exit_code == 1 and "--set applies to recipes" in refused.output
