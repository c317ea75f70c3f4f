"""``letsmap data stereo-depth``: KITTI odometry's depth truth from its stereo pairs, added through ``letsmap_cli``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from letsmap.api import DataFormatError, MissingDataError, hookimpl, require_dir

from .data_progress import data_progress
from .formats import kitti_odometry as odometry
from .stereo_depth import LEFT, RIGHT, StereoParams, write_kitti_odometry_depth

data_app = typer.Typer()


@hookimpl
def letsmap_cli(app: typer.Typer) -> None:
    app.add_typer(data_app, name="data")


def _stereo_sequences(root: Path) -> list[str]:
    """The sequences of an odometry root that have both image_0/ and image_1/."""
    folder = require_dir(root / "sequences", "KITTI odometry sequence folders <NN>/ with image_0/ and image_1/")
    names = sorted(p.name for p in folder.iterdir() if p.is_dir())
    return [name for name in names if {LEFT, RIGHT} <= set(odometry.cameras_on_disk(root, name))]


@data_app.command("stereo-depth")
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
        with data_progress() as bar:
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
