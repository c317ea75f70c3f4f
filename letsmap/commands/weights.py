"""``letsmap weights convert``: read a backbone checkpoint in any layout its kind knows, write LetsMap's.

A LetsMap run checkpoint (``checkpoints/<stage>/*.safetensors``) is read too: its backbone's weights,
built with the backbone config its recipe records (``-o`` overrides a field).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import ValidationError
from torch import Tensor

from letsmap.backbone import Backbone
from letsmap.commands.context import plugins_loaded
from letsmap.deploy.outputs import check_output
from letsmap.engine.checkpoint import CheckpointError, is_run_checkpoint, load_checkpoint
from letsmap.model import holds_own_encoder
from letsmap.recipe import apply_overrides
from letsmap.registry import UnknownKindError
from letsmap.weights import CheckpointMismatchError, is_letsmap_backbone_file, load_matching

app = typer.Typer(help="Backbone checkpoints.", no_args_is_help=True)
BACKBONE = "backbone."  # the prefix of the backbone's keys in a run checkpoint's model


@app.command("convert")
def convert(
    source: Annotated[Path, typer.Argument(help="Official .pth, HF safetensors/bin, or LetsMap safetensors.")],
    target: Annotated[Path, typer.Argument(help="Output .safetensors in the LetsMap layout.")],
    kind: Annotated[
        str | None, typer.Option(help="Backbone kind (default: dinov2, or the kind a LetsMap run checkpoint holds).")
    ] = None,
    option: Annotated[
        list[str],
        typer.Option("--option", "-o", help="Backbone config field, e.g. -o variant=vitb14 or -o arch.depth=12."),
    ] = None,  # type: ignore[assignment]
    strict: Annotated[bool, typer.Option(help="Refuse checkpoints whose keys do not all match.")] = True,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing target that is not an earlier conversion.")
    ] = False,
) -> None:
    """Convert a backbone checkpoint into LetsMap's safetensors layout (checked key by key); an earlier conversion
    at the target is replaced, any other file only with --overwrite, the source never."""
    if not source.is_file():
        typer.echo(f"checkpoint not found: {source}", err=True)
        raise typer.Exit(1)
    if target.suffix != ".safetensors":
        typer.echo(f"target must end in .safetensors, got {target}", err=True)
        raise typer.Exit(1)
    check_output(target, [source], ours=is_letsmap_backbone_file, overwrite=overwrite)  # before any work
    registry = plugins_loaded().registry
    recorded, run_state = _run_checkpoint_backbone(source) if is_run_checkpoint(source) else ({}, None)
    if run_state is not None and kind not in (None, recorded["kind"]):
        typer.echo(
            f"{source} is a LetsMap run checkpoint whose backbone is of kind '{recorded['kind']}', not '{kind}'; "
            "leave out --kind to convert that backbone",
            err=True,
        )
        raise typer.Exit(1)
    kind = kind or recorded.get("kind", "dinov2")
    try:
        spec = registry.spec("backbone", kind)
        settings = apply_overrides(recorded, option or []) | {"kind": kind}  # dotted keys nest: -o arch.depth=12
        config = spec.config.model_validate(settings)
    except UnknownKindError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    except (ValueError, ValidationError) as error:  # a malformed -o, or a value the config refuses
        typer.echo(f"backbone options: {error}", err=True)
        raise typer.Exit(1) from None
    backbone: Backbone = registry.build("backbone", config)
    try:
        if run_state is None:
            report = backbone.load_checkpoint(source, strict=strict)
        else:
            report = load_matching(backbone, run_state, strict=strict, source=str(source), layout="letsmap run")
    except CheckpointMismatchError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    backbone.save_checkpoint(target)
    typer.echo(f"{report}\nwrote {target}")


def _run_checkpoint_backbone(source: Path) -> tuple[dict[str, Any], dict[str, Tensor]]:
    """The backbone config a run checkpoint's recipe records, less its ``weights`` file (the checkpoint's
    weights replace them), and the backbone's weights (keys without ``backbone.``); exits 1 naming the
    file when the checkpoint is damaged."""
    try:
        checkpoint = load_checkpoint(source)
    except CheckpointError as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from None
    if holds_own_encoder(checkpoint.model):
        typer.echo(
            f"{source}: this run's semantic pathway has an encoder of its own (model.pathway_encoders = "
            "'per_pathway') beside the geometric one; a backbone file holds one encoder, so which to write is "
            "ambiguous: not converted",
            err=True,
        )
        raise typer.Exit(1)
    state = {k[len(BACKBONE) :]: v for k, v in checkpoint.model.items() if k.startswith(BACKBONE)}
    recorded = {k: v for k, v in checkpoint.meta["recipe"]["model"]["backbone"].items() if k != "weights"}
    return recorded, state
