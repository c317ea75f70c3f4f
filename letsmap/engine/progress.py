"""What a user sees while training: a rich progress bar (loss, LR, throughput, ETA) and JSONL metrics."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator, Sized
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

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

from letsmap.engine.run_folder import temporary_path

T = TypeVar("T")


def notice(message: str) -> None:
    """A line the user must read (e.g. a damaged checkpoint skipped on resume), on stderr."""
    print(message, file=sys.stderr, flush=True)


class MetricsLog:
    """Appends one JSON object per line to ``metrics.jsonl`` (rank 0 only)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path

    def rewind(self, stage: str, step: int) -> int:
        """Drop the rows ``stage`` logged after ``step`` (all of its rows when 0) and a line torn by a kill.

        A resumed stage replays the steps after its checkpoint: without this they would appear twice.
        Returns how many lines were dropped; the file is replaced atomically.
        """
        if self.path is None or not self.path.is_file():
            return 0
        kept, dropped = [], 0
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                row = None
            if row is None or (row.get("stage") == stage and (step == 0 or row.get("step", 0) > step)):
                dropped += 1
            else:
                kept.append(line + "\n")
        if dropped:
            temporary = temporary_path(self.path)
            temporary.write_text("".join(kept), encoding="utf-8")
            os.replace(temporary, self.path)
        return dropped

    def write(self, record: dict[str, Any]) -> None:
        if self.path is None:
            return
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps({"time": round(time.time(), 3), **clean}) + "\n")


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
