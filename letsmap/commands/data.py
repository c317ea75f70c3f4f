"""``letsmap data synth`` / ``preview`` (the procedural synthetic world), ``clip`` (a split as a video) and
``stereo-depth`` (KITTI odometry)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from letsmap.builtins.datasets.formats import kitti_odometry as odometry
from letsmap.builtins.datasets.stereo_depth import LEFT, RIGHT, StereoParams, write_kitti_odometry_depth
from letsmap.builtins.datasets.synthetic_world import SynthOptions, generate_dataset, write_preview
from letsmap.commands.context import load_or_exit, plugins_loaded
from letsmap.data.clip import write_split_clip
from letsmap.data.formats import DataFormatError, MissingDataError
from letsmap.data.formats.errors import require_dir
from letsmap.data.formats.video import VIDEO_SUFFIXES

app = typer.Typer(help="Synthetic datasets and depth truth.", no_args_is_help=True)

_COLUMNS = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            TimeRemainingColumn())  # fmt: skip


def parse_size(text: str) -> tuple[int, int]:
    """'192x640' -> (192, 640)."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected HxW such as 192x640, got '{text}'") from None
    return height, width


@app.command("synth")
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
    with Progress(*_COLUMNS) as bar:
        task = bar.add_task("rendering frames", total=sequences * frames)
        generate_dataset(out, options, progress=lambda done, total: bar.update(task, completed=done, total=total))
    typer.echo(f"wrote {sequences} x {frames} frames to {out}")


@app.command("preview")
def preview(
    dataset: Annotated[Path, typer.Argument(help="A folder written by 'letsmap data synth'.")],
    out: Annotated[Path, typer.Option("--out", help="PNG to write.")],
    timesteps: Annotated[int, typer.Option(help="Bands (timesteps) in the mosaic.")] = 3,
    stride: Annotated[int, typer.Option(help="Frames between bands.")] = 5,
) -> None:
    """Write a mosaic of cameras x timesteps with depth and colourised BEV truth."""
    write_preview(dataset, out, timesteps=timesteps, stride=stride)
    typer.echo(f"wrote {out}")


@app.command("clip")
def clip(
    recipe: Annotated[Path, typer.Argument(help="A recipe whose dataset to read (e.g. recipes/quickstart.toml).")],
    out: Annotated[Path, typer.Option("--out", help="Video file to write, e.g. town.mp4.")],
    split: Annotated[str, typer.Option(help="Split whose first sequence becomes the clip.")] = "val",
    frames: Annotated[int | None, typer.Option(min=1, help="At most this many frames (default: all).")] = None,
    fps: Annotated[float, typer.Option(min=1, help="Frames per second.")] = 10.0,
    set_: Annotated[list[str], typer.Option("--set", help="Override: dotted.path=value (TOML value).")] = None,  # type: ignore[assignment]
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


def _stereo_sequences(root: Path) -> list[str]:
    """The sequences of an odometry root that have both image_0/ and image_1/."""
    folder = require_dir(root / "sequences", "KITTI odometry sequence folders <NN>/ with image_0/ and image_1/")
    names = sorted(p.name for p in folder.iterdir() if p.is_dir())
    return [name for name in names if {LEFT, RIGHT} <= set(odometry.cameras_on_disk(root, name))]


@app.command("stereo-depth")
def stereo_depth(
    root: Annotated[Path, typer.Argument(help="KITTI odometry root with sequences/<NN>/image_0|image_1, calib.txt.")],
    out: Annotated[Path, typer.Option("--out", help="Cache root: <out>/sequences/<NN>/depth_0/<%06d>.png.")] = Path(
        ".cache/letsmap/kitti-odometry-depth"
    ),
    sequence: Annotated[list[str], typer.Option("--sequence", help="A sequence (repeatable); default: all.")] = None,  # type: ignore[assignment]
    num_disparities: Annotated[int, typer.Option(help="SGBM search range in pixels (multiple of 16).")] = 128,
    block_size: Annotated[int, typer.Option(help="SGBM block size (odd).")] = 5,
    max_depth: Annotated[float, typer.Option(help="Depth beyond this (metres) is written as invalid.")] = 80.0,
) -> None:
    """KITTI depth PNGs of image_0 from StereoSGBM on the rectified image_0/image_1 pairs (evaluation truth)."""
    try:
        params = StereoParams(num_disparities=num_disparities, block_size=block_size, max_depth=max_depth)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    try:
        sequences = sequence or _stereo_sequences(root)
        if not sequences:
            raise MissingDataError(root / "sequences", "a sequence folder <NN>/ with image_0/ and image_1/")
        with Progress(*_COLUMNS) as bar:
            task = bar.add_task("stereo depth")
            for name in sequences:
                bar.update(task, description=f"stereo depth {name}", completed=0)
                summary = write_kitti_odometry_depth(
                    root, out, name, params, progress=lambda done, total: bar.update(task, completed=done, total=total)
                )
                bar.console.print(
                    f"{name}: {summary.frames} frames, baseline {summary.baseline:.4f} m, fx {summary.fx:.3f} px, "
                    f"{summary.valid_fraction:.1%} of pixels valid, median depth {summary.median_depth:.2f} m"
                )
    except (MissingDataError, DataFormatError) as error:
        typer.echo(f"stereo-depth: {error}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"wrote the depth of {len(sequences)} sequence(s) to {out / 'sequences'}")
