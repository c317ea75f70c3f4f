"""The ``letsmap`` command line: recipes, plugins, schema (more commands join as the engine lands)."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Annotated, Literal

import tomli_w
import typer
from pydantic import ValidationError
from rich.console import Console
from rich.table import Table

from letsmap.commands import data as data_commands
from letsmap.commands import deploy as deploy_commands
from letsmap.commands import engine as engine_commands
from letsmap.commands import experiment as experiment_commands
from letsmap.commands import labels as labels_commands
from letsmap.commands import weights as weights_commands
from letsmap.commands.context import SetOption, load_or_exit, plugins_loaded, set_autoload
from letsmap.commands.plugin_commands import PluginCommandsGroup
from letsmap.engine.preflight import recipe_problems
from letsmap.experiment import check_sweep, is_sweep_file
from letsmap.model import build_model
from letsmap.recipe import RecipeError, load_recipe, recipe_schema
from letsmap.slots import PluginSpec

app = typer.Typer(help="LetsMap: label-efficient semantic BEV mapping.", no_args_is_help=True, cls=PluginCommandsGroup)
recipe_app = typer.Typer(help="Validate, show and run recipes.", no_args_is_help=True)
app.add_typer(recipe_app, name="recipe")
app.add_typer(weights_commands.app, name="weights")
app.add_typer(data_commands.app, name="data")
app.add_typer(experiment_commands.app, name="experiment")
app.add_typer(labels_commands.app, name="labels")

console = Console()
err_console = Console(stderr=True, soft_wrap=True)


@app.callback()
def main(
    no_plugins: Annotated[
        bool, typer.Option("--no-plugins", help="Do not autoload third-party plugins (built-ins still load).")
    ] = False,
    disable: Annotated[
        list[str],
        typer.Option("--disable", metavar="NAME", help="Do not load this plugin (entry-point name or distribution)."),
    ] = None,  # type: ignore[assignment]
    debug: Annotated[  # read by ErrorReportingGroup
        bool, typer.Option("--debug", help="Show an error's traceback instead of its one-line message.")
    ] = False,
) -> None:
    set_autoload(False if no_plugins else None, tuple(disable or ()))


@recipe_app.command("validate")
def recipe_validate(
    recipes: Annotated[list[Path], typer.Argument(help="Recipe files.")],
    set_: SetOption = None,  # type: ignore[assignment]
    data: Annotated[
        bool, typer.Option("--data", help="Also read (or generate) the dataset and count each stage's windows.")
    ] = False,
) -> None:
    """Validate recipes as ``recipe run`` would before training (with the same ``--set`` overrides, applied to
    each file), and sweep files (``*.sweep.toml`` / ``.json``) as ``experiment validate`` does; every problem of
    every file, exit 1 on any."""
    loaded = plugins_loaded()
    failures = 0
    for path in recipes:
        try:
            if is_sweep_file(path):
                if set_:
                    raise RecipeError(path, ["--set applies to recipes; a sweep sets its runs' overrides itself"])
                check = partial(experiment_commands.check_one, with_data=data)
                _, runs = check_sweep(path, experiment_commands.default_out(path), check)
                console.print(f"{path}: ok (a sweep of {len(runs)} runs)", soft_wrap=True)
                continue
            recipe = load_recipe(path, loaded.registry, set_ or []).recipe
            problems = recipe_problems(recipe, loaded.registry, build_model, data)
            if problems:
                raise RecipeError(path, problems)
            console.print(f"{path}: ok", soft_wrap=True)
        except RecipeError as error:
            failures += 1
            typer.echo(str(error), err=True)
    if failures:
        err_console.print(f"{failures} of {len(recipes)} recipe(s) invalid", style="red")
        raise typer.Exit(1)


@recipe_app.command("show")
def recipe_show(
    recipe: Path,
    set_: SetOption = None,  # type: ignore[assignment]
    format_: Annotated[Literal["json", "toml"], typer.Option("--format")] = "toml",
) -> None:
    """Print the fully resolved recipe with defaults filled in."""
    loaded = load_or_exit(recipe, set_ or [])
    data = loaded.recipe.model_dump(mode="json", exclude_none=True)
    typer.echo(json.dumps(data, indent=2) if format_ == "json" else tomli_w.dumps(data))


@recipe_app.command("run")
def recipe_run(
    recipe: Path,
    set_: SetOption = None,  # type: ignore[assignment]
    out: Annotated[Path | None, typer.Option("--out", help="Output folder (default runs/<name>).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out where it stopped.")] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Delete the run in --out (a LetsMap run folder only) and start over.")
    ] = False,
    nproc: Annotated[int, typer.Option("--nproc", min=1, help="Processes (DDP through torchrun).")] = 1,
) -> None:
    """Run a recipe's stages: train, checkpoint, evaluate (exit 3: loss diverged, 130: stopped)."""
    engine_commands.run(recipe, set_ or [], out, resume, overwrite, nproc)


app.command("eval")(engine_commands.eval_command)
app.command("infer")(deploy_commands.infer_command)
app.command("export")(deploy_commands.export_command)


@app.command("plugins")
def plugins_table() -> None:
    """List every registered kind: slot, kind, providing distribution, requires, provides, capabilities."""
    loaded = plugins_loaded()
    table = Table(title="LetsMap plugins")
    for column in ("slot", "kind", "provider", "requires", "provides", "capabilities"):
        table.add_column(column)
    for entry in loaded.registry:
        spec = entry.spec
        caps = ", ".join(f"{k}={v}" for k, v in spec.capabilities.items())
        table.add_row(entry.slot, spec.kind, entry.provider, _requires_text(spec), str(spec.provides), caps)
    Console(width=200).print(table)
    for message in loaded.skipped:
        typer.echo(message, err=True)


def _requires_text(spec: PluginSpec) -> str:
    """A kind's requirements; one that follows the config shows those of its defaults."""
    if not callable(spec.requires):
        return str(spec.requires)
    try:
        defaults = spec.config()
    except ValidationError:  # a config with required fields
        return "depends on the config"
    return f"{spec.requirements(defaults) or 'nothing'} with the defaults (depends on the config)"


@app.command("schema")
def schema() -> None:
    """Print the JSON Schema of recipes (for editors)."""
    typer.echo(json.dumps(recipe_schema(plugins_loaded().registry), indent=2))


if __name__ == "__main__":
    app()
