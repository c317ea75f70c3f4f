"""``letsmap experiment run SWEEP``: every arm x seed of a sweep through the engine, then one table;
``letsmap experiment validate SWEEP``: what ``run`` checks before its first run."""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Annotated

import typer

from letsmap.commands.context import plugins_loaded
from letsmap.engine.preflight import recipe_problems
from letsmap.engine.run_folder import RunFolder
from letsmap.engine.runner import run_recipe
from letsmap.experiment import check_sweep, failed_runs, run_sweep
from letsmap.model import build_model
from letsmap.recipe import RecipeError, load_recipe, run_differences

app = typer.Typer(help="Sweeps over recipes.", no_args_is_help=True)


def run_one(recipe: Path, overrides: list[str], out: Path) -> Mapping[str, float]:
    """Train one sweep run (resuming a run folder left by an interrupted sweep); last stage's metrics."""
    loaded = load_recipe(recipe, plugins_loaded().registry, overrides)
    resume = RunFolder(out).marker.is_file()
    results = run_recipe(loaded.recipe, plugins_loaded(), out, resume=resume)
    return results[loaded.recipe.stages[-1].name]


def check_one(recipe: Path, overrides: list[str], with_data: bool = True) -> None:
    """Everything ``recipe run`` checks before training, for one sweep run: the recipe, then (``with_data``) its
    data (the dataset read, or generated, once per data section; each stage's labelled windows against its batch)."""
    registry = plugins_loaded().registry
    loaded = load_recipe(recipe, registry, overrides)
    problems = recipe_problems(loaded.recipe, registry, build_model, with_data)
    if problems:
        raise RecipeError(recipe, problems)


def drift_of(recipe: Path, overrides: list[str], stored: Path) -> list[str]:
    """How a finished sweep run differs from what ``recipe`` with ``overrides`` runs now (``run_differences``)."""
    return run_differences(recipe, overrides, stored, plugins_loaded().registry)


def default_out(sweep: Path) -> Path:
    return Path("runs") / "sweeps" / sweep.stem


OutOption = Annotated[Path | None, typer.Option("--out", help="Output folder (default runs/sweeps/<file stem>).")]


@app.command("run")
def run(
    sweep: Annotated[Path, typer.Argument(help="Sweep file (TOML or JSON), see letsmap.experiment.")],
    out: OutOption = None,
    seeds: Annotated[list[int] | None, typer.Option("--seed", help="Run only this seed (repeatable).")] = None,
    arms: Annotated[list[str] | None, typer.Option("--arm", help="Run only this arm, e.g. fraction=0.01 "
                                                   "(repeatable).")] = None,
) -> None:
    """Run a sweep (finished runs are skipped) and write results.md / results.csv (exit 1 if a run failed)."""
    out = out or default_out(sweep)
    try:
        table = run_sweep(sweep, out, run_one, log=typer.echo, check=check_one, seeds=seeds or None,
                          arms=arms or None, drift=drift_of)
    except RecipeError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    typer.echo(table.read_text())
    typer.echo(f"tables: {table} and {table.with_suffix('.csv')}")
    failed = failed_runs(sweep, out)
    if failed:
        typer.echo(f"{len(failed)} run(s) failed, the others finished: {', '.join(failed)} (see failed.json in "
                   "each run's folder)", err=True)
        raise typer.Exit(1)


@app.command("validate")
def validate(
    sweep: Annotated[Path, typer.Argument(help="Sweep file (TOML or JSON), see letsmap.experiment.")],
    out: OutOption = None,
    data: Annotated[bool, typer.Option("--data", help="Also read (or generate) each grid point's dataset.")] = False,
) -> None:
    """Check a sweep as ``experiment run`` does before its first run: the file, every planned run's recipe
    (``--data``: and its data), and results in ``--out`` made with another recipe; exit 1 listing every problem."""
    try:
        _, runs = check_sweep(sweep, out or default_out(sweep), partial(check_one, with_data=data), drift=drift_of)
    except RecipeError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    typer.echo(f"{sweep}: ok ({len(runs)} runs)")
