"""``letsmap labels select``: which training windows to label, chosen by a label strategy before any label exists.

Exit codes: 0 written, 1 a recipe / budget / pool / checkpoint / output problem (one message naming it). The
split is written through a temporary file renamed into place; ``--out`` replaces only a split this command wrote
(``--overwrite`` anything else that is a file).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from letsmap.commands.context import SetOption, load_or_exit, plugins_loaded
from letsmap.data.splits import LabelSplitError, read_split_file
from letsmap.deploy.outputs import check_output
from letsmap.engine.label_selection import select_labels
from letsmap.engine.run_folder import write_replacing

app = typer.Typer(help="Label splits: which windows to send to the annotators.", no_args_is_help=True)


def written_by_select(path: Path) -> bool:
    """Whether ``path`` is a label split that ``labels select`` wrote (which it may replace)."""
    try:
        return read_split_file(path).method == "selected"
    except LabelSplitError:
        return False


@app.command("select")
def select(
    recipe: Annotated[Path, typer.Argument(help="Recipe whose dataset and finetuning stage the split is for.")],
    budget: Annotated[str, typer.Option("--budget", help="Windows to label: a percentage ('1%') or a count ('15').")],
    strategy: Annotated[str, typer.Option("--strategy", help="A label_strategy kind (letsmap plugins).")],
    out: Annotated[Path, typer.Option("--out", help="The split file to write (JSON, as a run's labels/*.json).")],
    checkpoint: Annotated[
        Path | None,
        typer.Option("--checkpoint", help="Pretrained checkpoint of the recipe (read by feature strategies)."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="The strategy's seed (the same seed, the same split).")] = 0,
    stage: Annotated[
        str | None, typer.Option("--stage", help="Finetuning stage to choose for (default: the last).")
    ] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an --out it did not write.")] = False,
    set_: SetOption = None,  # type: ignore[assignment]
    option: Annotated[
        list[str] | None,
        typer.Option("--option", "-o", help="A field of the strategy's config, e.g. -o pathway=geometric."),
    ] = None,
) -> None:
    """Choose the windows to label from the training windows of a recipe's finetuning stage (no label read) and write
    the split a stage reads with labels = { mode = "file", path = "OUT" }."""
    check_output(out, [recipe, *([checkpoint] if checkpoint else [])], written_by_select, overwrite)
    loaded = load_or_exit(recipe, set_ or [])
    split = select_labels(loaded.recipe, plugins_loaded(), strategy, budget, seed, checkpoint, stage,
                          options=option or [])
    out.parent.mkdir(parents=True, exist_ok=True)
    write_replacing(out, lambda partial: partial.write_text(split.to_json() + "\n", encoding="utf-8"))
    typer.echo(f"wrote {out}: {len(split.ids)} of {split.pool_size} training windows ({strategy}, seed {seed})")
