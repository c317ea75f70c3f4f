"""The logger contract: where a run's metrics records and pictures go (``runtime.loggers`` picks them).

A logger plugin's factory takes its config and returns a ``LoggerBuilder``: called on rank 0 with
the prepared run folder once the run starts, it returns a ``RunLogger``. Every record the engine
logs (a training step, an evaluation, an event; what ``metrics.jsonl`` holds) and every picture it
draws reaches every logger, so a third party adds W&B or MLflow without touching the engine.
Every call into a logger goes through ``plugin_code``: a logger that raises stops the run naming it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from letsmap.plugin_manager import plugin_code
from letsmap.registry import Registry

T = TypeVar("T")


class RunLogger(ABC):
    """One destination of a run's records and pictures (rank 0 only)."""

    @abstractmethod
    def record(self, record: Mapping[str, Any]) -> None:
        """One record: ``stage``, usually ``step``, an ``event`` name for non-step records, and values."""

    def rewind(self, stage: str, step: int) -> int:
        """A resumed ``stage`` replays the steps after ``step`` (all when 0): drop what was logged for them
        where the destination allows it; returns how many records were dropped (default: none)."""
        return 0

    def picture(self, stage: str, step: int, name: str, rgb: np.ndarray) -> None:  # noqa: B027 - optional
        """One picture ``[H, W, 3]`` uint8 drawn at an evaluation (``name`` as its PNG under pictures/)."""

    def close(self) -> None:  # noqa: B027 - optional
        """Flush and release whatever the logger holds; called once when the run ends (also on failure)."""


LoggerBuilder = Callable[[Path], RunLogger]  # called with the run folder's root


@dataclass(frozen=True)
class NamedLogger:
    """A logger builder with the plugin (distribution) and kind it comes from, for the message when it fails."""

    plugin: str
    kind: str
    build: LoggerBuilder

    def call(self, method: str, function: Callable[..., T], *args: Any) -> T:
        """One call into this logger, guarded by ``letsmap.plugin_manager.plugin_code``."""
        remedy = f"fix the plugin or leave '{self.kind}' out of runtime.loggers"
        with plugin_code(self.plugin, f"logger '{self.kind}': {method}", remedy):
            return function(*args)


class RunLog:
    """The run's loggers as one: nothing is logged before ``open`` (other ranks never open it)."""

    def __init__(self, builders: Sequence[NamedLogger]) -> None:
        self._builders = list(builders)
        self._loggers: list[tuple[NamedLogger, RunLogger]] = []

    @classmethod
    def from_configs(cls, registry: Registry, configs: Sequence[Any]) -> RunLog:
        """The loggers ``runtime.loggers`` names, each built by its kind's factory."""
        return cls(
            [NamedLogger(registry.get("logger", c.kind).provider, c.kind, registry.build("logger", c)) for c in configs]
        )

    def open(self, root: Path) -> None:
        self._loggers = [(named, named.call("builder", named.build, root)) for named in self._builders]

    def write(self, record: Mapping[str, Any]) -> None:
        for named, logger in self._loggers:
            named.call("record", logger.record, record)

    def rewind(self, stage: str, step: int) -> int:
        """Every logger rewound (see ``RunLogger.rewind``); the most records any of them dropped."""
        return max((named.call("rewind", logger.rewind, stage, step) for named, logger in self._loggers), default=0)

    def pictures(self, stage: str, step: int, pictures: Mapping[str, np.ndarray]) -> None:
        for name, rgb in pictures.items():
            for named, logger in self._loggers:
                named.call("picture", logger.picture, stage, step, name, rgb)

    def close(self) -> None:
        loggers, self._loggers = self._loggers, []
        for named, logger in loggers:
            named.call("close", logger.close)
