"""``letsmap data clip``: a split of a recipe's dataset as a video. Dataset plugins add their own data commands
(``synth`` and ``preview`` of the synthetic world, ``stereo-depth`` of KITTI odometry) through ``letsmap_cli``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from letsmap.commands.context import SetOption, load_or_exit, plugins_loaded
from letsmap.data.clip import write_split_clip
from letsmap.data.formats.errors import DataFormatError, MissingDataError
from letsmap.data.formats.video import VIDEO_SUFFIXES

app = typer.Typer(help="Datasets: videos of a split, and what dataset plugins add.", no_args_is_help=True)


@app.command("clip")
def clip(
    recipe: Annotated[Path, typer.Argument(help="A recipe whose dataset to read (e.g. recipes/quickstart.toml).")],
    out: Annotated[Path, typer.Option("--out", help="Video file to write, e.g. town.mp4.")],
    split: Annotated[str, typer.Option(help="Split whose first sequence becomes the clip.")] = "val",
    frames: Annotated[int | None, typer.Option(min=1, help="At most this many frames (default: all).")] = None,
    fps: Annotated[float, typer.Option(min=1, help="Frames per second.")] = 10.0,
    set_: SetOption = None,  # type: ignore[assignment]
) -> None:
    """Write camera 0 of a split's first sequence (the synthetic world's validation town) as a video."""
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        typer.echo(f"--out {out}: expected a video file ({', '.join(VIDEO_SUFFIXES)})", err=True)
        raise typer.Exit(1)
    loaded = load_or_exit(recipe, set_ or [])
    try:
        source = plugins_loaded().registry.build("dataset", loaded.recipe.data)
        count = write_split_clip(source, split, out, frames, fps)
    except (DataFormatError, MissingDataError, ValueError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"wrote {out}: {count} frames of split '{split}'")
