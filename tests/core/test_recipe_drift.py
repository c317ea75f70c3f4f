"""A finished run's recipe.json against the recipe as it resolves now (``letsmap.recipe.drift``), and the sweep
check built on it: an edited base recipe is seen, a same recipe spelt with other overrides is not a change."""

from __future__ import annotations

import json
import os
from pathlib import Path

from typer.testing import CliRunner

from letsmap.cli import app
from letsmap.experiment import load_sweep, plan_runs
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe, recipe_differences

TINY_RECIPE = Path(__file__).resolve().parents[1] / "engine" / "tiny_real.toml"


def _resolved(path: Path, overrides: list[str]) -> dict:
    return load_recipe(path, load_plugins(autoload=False).registry, overrides).recipe.model_dump(mode="json")


def test_the_same_recipe_has_no_differences_and_a_changed_leaf_is_named_with_both_values() -> None:
    registry = load_plugins(autoload=False).registry
    run = _resolved(TINY_RECIPE, [])
    assert recipe_differences(run, run, registry) == []
    now = _resolved(TINY_RECIPE, ["stages.1.optimizer.lr=0.02", "seed=7"])
    lr = run["stages"][1]["optimizer"]["lr"]
    assert sorted(recipe_differences(run, now, registry)) == [
        "seed: 1 (the run), 7 (now)", f"stages.1.optimizer.lr: {lr!r} (the run), 0.02 (now)"]


def test_a_field_added_since_with_the_default_the_run_had_is_no_difference() -> None:
    registry = load_plugins(autoload=False).registry
    now = _resolved(TINY_RECIPE, [])
    older = json.loads(json.dumps(now))
    del older["model"]["pathway_encoders"]  # a recipe.json written before the field existed
    assert recipe_differences(older, now, registry) == []
    per_pathway = _resolved(TINY_RECIPE, ["model.backbone.frozen=false", "model.pathway_encoders=\"per_pathway\""])
    assert any(d.startswith("model.pathway_encoders:") for d in recipe_differences(older, per_pathway, registry))


def test_a_stored_recipe_the_schema_no_longer_takes_is_one_difference_saying_so() -> None:
    registry = load_plugins(autoload=False).registry
    now = _resolved(TINY_RECIPE, [])
    renamed = {**now, "retired_field": 1}
    (difference,) = recipe_differences(renamed, now, registry, "run/recipe.json")
    assert difference.startswith("run/recipe.json no longer validates:") and "retired_field" in difference


def _finished_run(sweep: Path, out: Path, base: Path) -> list[Path]:
    """Each planned run's folder as a finished run of the base recipe as it resolves now."""
    folders = []
    for item in plan_runs(load_sweep(sweep), out):
        item.out.mkdir(parents=True)
        (item.out / "recipe.json").write_text(json.dumps(_resolved(base, list(item.overrides))))
        (item.out / "result.json").write_text(json.dumps({"overrides": list(item.overrides), "metrics": {}}))
        folders.append(item.out)
    return folders


def test_a_sweep_refuses_runs_made_before_its_base_recipe_changed_and_keeps_equal_ones(tmp_path: Path) -> None:
    base = tmp_path / "base.toml"
    base.write_text(f'extends = "{TINY_RECIPE}"\n')
    sweep = tmp_path / "s.sweep.toml"
    sweep.write_text('name = "s"\nbase = "base.toml"\nseeds = [0]\n[grid]\n"stages.1.optimizer.lr" = [0.01]\n')
    out = tmp_path / "out"
    (folder,) = _finished_run(sweep, out, base)
    command = ["--no-plugins", "experiment", "validate", str(sweep), "--out", str(out)]
    assert CliRunner().invoke(app, command).exit_code == 0
    record = json.loads((folder / "result.json").read_text())
    record["overrides"] = ["stages.1.optimizer.lr=0.010", *record["overrides"][1:]]  # same value, other spelling
    (folder / "result.json").write_text(json.dumps(record))
    assert CliRunner().invoke(app, command).exit_code == 0
    base.write_text(f'extends = "{TINY_RECIPE}"\ndescription = "edited since"\n')
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert f"{folder}: finished with another recipe than this sweep resolves to now" in result.output
    assert "description: '' (the run), 'edited since' (now)" in result.output


def test_a_run_whose_starting_checkpoint_was_written_again_since_is_refused(tmp_path: Path) -> None:
    checkpoint = tmp_path / "pretrained.safetensors"
    checkpoint.write_bytes(b"weights")
    sweep = tmp_path / "s.sweep.toml"
    sweep.write_text(f'name = "s"\nbase = "{TINY_RECIPE}"\nseeds = [0]\nset = ["stages.1.init_from={checkpoint}"]\n'
                     '[grid]\n"stages.1.optimizer.lr" = [0.01]\n')
    out = tmp_path / "out"
    (folder,) = _finished_run(sweep, out, TINY_RECIPE)
    started = (folder / "recipe.json").stat().st_mtime
    os.utime(checkpoint, (started - 60, started - 60))  # written before the run started: kept
    command = ["--no-plugins", "experiment", "validate", str(sweep), "--out", str(out)]
    assert CliRunner().invoke(app, command).exit_code == 0
    os.utime(checkpoint, (started + 60, started + 60))  # its pretraining was run again afterwards
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 1
    assert f"stages.1.init_from: {checkpoint} was written after this run started" in result.output
