"""``letsmap data synth`` and ``letsmap data preview``: the synthetic world's commands (through ``letsmap_cli``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from letsmap.api import hookimpl

from ..data_progress import data_progress
from . import SynthOptions, generate_dataset, write_preview

data_app = typer.Typer()


@hookimpl
def letsmap_cli(app: typer.Typer) -> None:
    app.add_typer(data_app, name="data")


def parse_size(text: str) -> tuple[int, int]:
    """'192x640' -> (192, 640)."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected HxW such as 192x640, got '{text}'") from None
    return height, width


@data_app.command("synth")
def synth(
    out: Annotated[Path, typer.Argument(help="Folder that receives kitti360/ and kitti360_bev/.")],
    sequences: Annotated[int, typer.Option(help="Sequences (towns).")] = 2,
    frames: Annotated[int, typer.Option(help="Frames per sequence.")] = 200,
    size: Annotated[str, typer.Option(help="Image size HxW.")] = "192x640",
    seed: Annotated[int, typer.Option(help="Seed: same seed, same bytes.")] = 0,
    val_sequences: Annotated[int, typer.Option(help="Last sequences kept for validation.")] = 1,
    moving_objects: Annotated[bool, typer.Option(help="Let people and some cars move.")] = False,
    workers: Annotated[int, typer.Option(help="Rendering processes (output does not depend on it).")] = 1,
) -> None:
    """Generate a procedural multi-camera driving dataset in the KITTI-360 + KITTI-360-BEV layouts."""
    height, width = parse_size(size)
    if (out / "kitti360").exists():
        typer.echo(f"{out / 'kitti360'} exists already: choose another folder or remove it", err=True)
        raise typer.Exit(1)
    options = SynthOptions(
        seed=seed, sequences=sequences, frames=frames, height=height, width=width,
        val_sequences=val_sequences, moving_objects=moving_objects, workers=workers,
    )  # fmt: skip
    with data_progress() as bar:
        task = bar.add_task("rendering frames", total=sequences * frames)
        generate_dataset(out, options, progress=lambda done, total: bar.update(task, completed=done, total=total))
    typer.echo(f"wrote {sequences} x {frames} frames to {out}")


@data_app.command("preview")
def preview(
    dataset: Annotated[Path, typer.Argument(help="A folder written by 'letsmap data synth'.")],
    out: Annotated[Path, typer.Option("--out", help="PNG to write.")],
    timesteps: Annotated[int, typer.Option(help="Bands (timesteps) in the mosaic.")] = 3,
    stride: Annotated[int, typer.Option(help="Frames between bands.")] = 5,
) -> None:
    """Write a mosaic of cameras x timesteps with depth and colourised BEV truth."""
    write_preview(dataset, out, timesteps=timesteps, stride=stride)
    typer.echo(f"wrote {out}")
