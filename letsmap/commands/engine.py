"""Engine commands: ``letsmap recipe run`` (with ``--nproc`` through torchrun) and ``letsmap eval``.

Exit codes: 0 done, 1 a recipe / folder / checkpoint problem (nothing trained), 3 the loss
diverged (last good checkpoint kept), 130 stopped by Ctrl-C after writing a checkpoint.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from letsmap.commands.context import SetOption, load_or_exit, plugin_arguments, plugins_loaded
from letsmap.engine.distributed import launch_torchrun
from letsmap.engine.metrics import markdown_table, table_notes
from letsmap.engine.offline import evaluate_checkpoint
from letsmap.engine.preflight import check_runnable
from letsmap.engine.runner import run_recipe
from letsmap.engine.stage_loop import RunInterrupted, TrainingDiverged
from letsmap.model import build_model

EXIT_PROBLEM, EXIT_DIVERGED, EXIT_INTERRUPTED = 1, 3, 130


def run(
    recipe: Path,
    overrides: list[str],
    out: Path | None,
    resume: bool,
    overwrite: bool,
    nproc: int,
) -> None:
    """Validate, then train every stage of ``recipe`` into ``out`` (default ``runs/<name>``)."""
    loaded = load_or_exit(recipe, overrides)
    out = out or Path("runs") / loaded.recipe.name
    if nproc > 1 and "WORLD_SIZE" not in os.environ:
        # before torchrun starts: a bad recipe prints one message, not one per worker (each worker checks again)
        check_runnable(loaded.recipe, plugins_loaded().registry, build_model, nproc)
        args = ["letsmap.cli", *plugin_arguments(), "recipe", "run", str(recipe)]
        args += [f"--set={o}" for o in overrides] + ["--out", str(out)]
        args += ["--resume"] * resume + ["--overwrite"] * overwrite
        raise typer.Exit(launch_torchrun(nproc, args))
    try:
        results = run_recipe(loaded.recipe, plugins_loaded(), out, resume=resume, overwrite=overwrite)
    except TrainingDiverged as error:
        typer.echo(f"training diverged: {error}", err=True)
        raise typer.Exit(EXIT_DIVERGED) from None
    except RunInterrupted as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    if int(os.environ.get("RANK", "0")) == 0:
        typer.echo(markdown_table(results) + "\n" + table_notes(results))
        typer.echo(f"run folder: {out}")


def eval_command(
    recipe: Annotated[Path, typer.Argument(help="Recipe whose data and model the checkpoint belongs to.")],
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="A .safetensors checkpoint of a run.")],
    set_: SetOption = None,  # type: ignore[assignment]
    stage: Annotated[str | None, typer.Option(help="Stage whose validation split to use (default: last).")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Output folder (default: the checkpoint's).")] = None,
    allow_untrained_head: Annotated[
        bool, typer.Option("--allow-untrained-head", help="Score the mIoU of a checkpoint whose BEV head is untrained.")
    ] = False,
) -> None:
    """Evaluate a checkpoint beside the priors: IoU per class, mIoU and depth metrics as JSON and a Markdown table."""
    loaded = load_or_exit(recipe, set_ or [])
    rows = evaluate_checkpoint(
        loaded.recipe,
        checkpoint,
        plugins_loaded(),
        out or checkpoint.parent,
        stage,
        allow_untrained_head=allow_untrained_head,
    )
    typer.echo(markdown_table(rows) + "\n" + table_notes(rows))

