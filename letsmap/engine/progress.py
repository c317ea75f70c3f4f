"""What a user sees while training: a rich progress bar (loss, LR, throughput, ETA) and notices on stderr."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sized
from contextlib import contextmanager
from types import TracebackType
from typing import TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
    track,
)

T = TypeVar("T")


def notice(message: str) -> None:
    """A line the user must read (e.g. a damaged checkpoint skipped on resume), on stderr."""
    print(message, file=sys.stderr, flush=True)


class StageProgress:
    """A progress bar over a stage's steps; silent when ``enabled`` is false (other ranks, tests)."""

    def __init__(self, stage: str, total_steps: int, start_step: int, enabled: bool) -> None:
        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("loss {task.fields[loss]}  lr {task.fields[lr]}  {task.fields[speed]} samples/s"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            disable=not enabled,
        )
        self._task = self._progress.add_task(
            stage, total=total_steps, completed=start_step, loss="-", lr="-", speed="-"
        )
        self._last = time.perf_counter()

    def __enter__(self) -> StageProgress:
        self._progress.start()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        self._progress.stop()

    def advance(self, loss: float, lr: float, samples: int) -> float:
        """One step done; returns the throughput in samples per second since the last step."""
        now = time.perf_counter()
        speed = samples / max(now - self._last, 1e-9)
        self._last = now
        self._progress.update(self._task, advance=1, loss=f"{loss:.4f}", lr=f"{lr:.2e}", speed=f"{speed:.1f}")
        return speed


def evaluation_progress(batches: Iterable[T], stage: str, enabled: bool) -> Iterator[T]:
    """The evaluation batches behind a progress bar ("eval <stage>"), so no pass runs silently."""
    total = len(batches) if isinstance(batches, Sized) else None
    yield from track(batches, f"eval {stage}", total=total, console=Console(stderr=True), disable=not enabled)


@contextmanager
def task_progress(description: str, enabled: bool) -> Iterator[Callable[[int, int], None]]:
    """A progress bar moved by the callback it yields, ``(done, total)``, for work that is no loop of the caller's
    (a plugin's, such as a label strategy's selection)."""
    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=Console(stderr=True), disable=not enabled,
    ) as bar:  # fmt: skip
        task = bar.add_task(description, total=None)
        yield lambda done, total: bar.update(task, completed=done, total=total)
