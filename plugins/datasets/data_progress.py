"""The progress bar of the built-in data commands: frames done of all, elapsed and remaining time."""

from __future__ import annotations

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


def data_progress() -> Progress:
    """A rich progress bar for a command that writes many frames."""
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn()
    )
