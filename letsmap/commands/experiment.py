"""``letsmap experiment run SWEEP``: every arm x seed of a sweep through the engine, then one table."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated

import typer

from letsmap.commands.context import plugins_loaded
from letsmap.engine.preflight import data_problems, run_problems
from letsmap.engine.run_folder import RunFolder
from letsmap.engine.runner import run_recipe
from letsmap.errors import LetsMapError
from letsmap.experiment import failed_runs, run_sweep
from letsmap.model import build_model
from letsmap.recipe import RecipeError, load_recipe

app = typer.Typer(help="Sweeps over recipes.", no_args_is_help=True)


def run_one(recipe: Path, overrides: list[str], out: Path) -> Mapping[str, float]:
    """Train one sweep run (resuming a run folder left by an interrupted sweep); last stage's metrics."""
    loaded = load_recipe(recipe, plugins_loaded().registry, overrides)
    resume = RunFolder(out).marker.is_file()
    results = run_recipe(loaded.recipe, plugins_loaded(), out, resume=resume)
    return results[loaded.recipe.stages[-1].name]


def check_one(recipe: Path, overrides: list[str]) -> None:
    """Everything ``recipe run`` checks before training, for one sweep run: the recipe, then its data (the
    dataset read, or generated, once per data section; each stage's labelled windows against its batch)."""
    registry = plugins_loaded().registry
    loaded = load_recipe(recipe, registry, overrides)
    problems = run_problems(loaded.recipe, registry, build_model)
    if not problems:
        try:
            problems = data_problems(loaded.recipe, registry.build("dataset", loaded.recipe.data))
        except (LetsMapError, ValueError) as error:  # a dataset that cannot be read: this point's problem
            problems = [f"data: {error}"]
    if problems:
        raise RecipeError(recipe, problems)


@app.command("run")
def run(
    sweep: Annotated[Path, typer.Argument(help="Sweep file (TOML or JSON), see letsmap.experiment.")],
    out: Annotated[Path | None, typer.Option("--out", help="Output folder (default runs/sweeps/<file stem>).")] = None,
) -> None:
    """Run a sweep (finished runs are skipped) and write results.md / results.csv (exit 1 if a run failed)."""
    out = out or Path("runs") / "sweeps" / sweep.stem
    try:
        table = run_sweep(sweep, out, run_one, log=typer.echo, check=check_one)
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
