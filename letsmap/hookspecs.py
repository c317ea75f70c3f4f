"""Typed pluggy hook specifications: one hook per slot, plus lifecycle hooks of the engine.

A plugin module implements any subset of these with ``@letsmap.hookspecs.hookimpl`` and is
listed under the ``letsmap`` entry-point group of its distribution. A lifecycle hook of a run
(``letsmap_run_start``, ``letsmap_stage_end``, ``letsmap_evaluated``) that raises, exits or raises
``KeyboardInterrupt`` stops the run with one message naming its plugin (exit 1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pluggy

from letsmap.slots import PluginSpec

if TYPE_CHECKING:
    import typer

PROJECT = "letsmap"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def letsmap_backbones() -> Sequence[PluginSpec]:
    """Image encoders: ``[N, 3, H, W]`` -> multi-scale features. Called once at plugin loading."""


@hookspec
def letsmap_adapters() -> Sequence[PluginSpec]:
    """Pathway adapters over the backbone's multi-scale features. Called once at loading."""


@hookspec
def letsmap_fields() -> Sequence[PluginSpec]:
    """Density fields: features + 3D points -> volumetric density. Called once at loading."""


@hookspec
def letsmap_liftings() -> Sequence[PluginSpec]:
    """Lifting strategies: 2D features (+ density) -> voxel features. Called once at loading."""


@hookspec
def letsmap_pretexts() -> Sequence[PluginSpec]:
    """Pretext tasks and losses (photometric, T-MAE, BEV cross-entropy, ...). Called once."""


@hookspec
def letsmap_heads() -> Sequence[PluginSpec]:
    """Output heads (RGB reconstruction, BEV semantics, ...). Called once at loading."""


@hookspec
def letsmap_datasets() -> Sequence[PluginSpec]:
    """Datasets yielding ``letsmap.data.Sample`` windows. Called once at loading."""


@hookspec
def letsmap_loggers() -> Sequence[PluginSpec]:
    """Run loggers (``letsmap.engine.loggers.RunLogger``): where metrics and pictures go. Called once."""


@hookspec
def letsmap_label_strategies() -> Sequence[PluginSpec]:
    """Label-selection strategies (``letsmap.data.label_strategy.LabelStrategy``): which windows of an unlabelled
    pool ``letsmap labels select`` sends to the annotators. Called once at loading."""


@hookspec
def letsmap_cli(app: typer.Typer) -> None:
    """Add commands to the ``letsmap`` command line, as pytest's ``pytest_addoption`` adds options: register
    commands or groups on ``app`` (``app.add_typer(group, name="data")``); a group named like a built-in one
    joins its commands to it. Called once per process, when the command line first looks a command up."""


@hookspec
def letsmap_run_start(recipe: Mapping[str, Any], out_dir: Path) -> None:
    """Called on rank 0 after the output folder is prepared and before the first stage runs."""


@hookspec
def letsmap_stage_end(stage: str, metrics: Mapping[str, float], out_dir: Path) -> None:
    """Called on rank 0 when a stage has finished, with its last evaluation metrics."""


@hookspec
def letsmap_evaluated(stage: str, step: int, metrics: Mapping[str, float]) -> None:
    """Called on rank 0 after every evaluation, with the all-reduced metrics."""
