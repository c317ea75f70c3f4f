"""``letsmap weights convert``: read a backbone checkpoint in any layout its kind knows, write LetsMap's."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError

from letsmap.backbone import Backbone, CheckpointMismatchError
from letsmap.commands.context import plugins_loaded
from letsmap.recipe import apply_overrides
from letsmap.registry import UnknownKindError

app = typer.Typer(help="Backbone checkpoints.", no_args_is_help=True)


@app.command("convert")
def convert(
    source: Annotated[Path, typer.Argument(help="Official .pth, HF safetensors/bin, or LetsMap safetensors.")],
    target: Annotated[Path, typer.Argument(help="Output .safetensors in the LetsMap layout.")],
    kind: Annotated[str, typer.Option(help="Backbone kind.")] = "dinov2",
    option: Annotated[
        list[str],
        typer.Option("--option", "-o", help="Backbone config field, e.g. -o variant=vitb14 or -o arch.depth=12."),
    ] = None,  # type: ignore[assignment]
    strict: Annotated[bool, typer.Option(help="Refuse checkpoints whose keys do not all match.")] = True,
) -> None:
    """Convert a backbone checkpoint into LetsMap's safetensors layout (checked key by key)."""
    if not source.is_file():
        typer.echo(f"checkpoint not found: {source}", err=True)
        raise typer.Exit(1)
    if target.suffix != ".safetensors":
        typer.echo(f"target must end in .safetensors, got {target}", err=True)
        raise typer.Exit(1)
    registry = plugins_loaded().registry
    try:
        spec = registry.spec("backbone", kind)
        settings = apply_overrides({}, option or []) | {"kind": kind}  # dotted keys nest: -o arch.depth=12
        config = spec.config.model_validate(settings)
    except UnknownKindError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    except (ValueError, ValidationError) as error:  # a malformed -o, or a value the config refuses
        typer.echo(f"backbone options: {error}", err=True)
        raise typer.Exit(1) from None
    backbone: Backbone = registry.build("backbone", config)
    try:
        report = backbone.load_checkpoint(source, strict=strict)
    except CheckpointMismatchError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    backbone.save_checkpoint(target)
    typer.echo(f"{report}\nwrote {target}")
