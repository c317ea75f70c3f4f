"""The ``jsonl`` logger: one JSON object per record appended to ``metrics.jsonl`` in the run folder."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from letsmap.api import LoggerBuilder, PluginSpec, RunFolder, RunLogger, hookimpl, spec, temporary_path


class JsonlLoggerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["jsonl"] = "jsonl"


class JsonlLogger(RunLogger):
    """Appends records with their wall time; non-finite floats become null (JSON has no NaN)."""

    def __init__(self, config: JsonlLoggerConfig, root: Path) -> None:
        self.path = RunFolder(root).metrics

    def rewind(self, stage: str, step: int) -> int:
        """Drop the rows ``stage`` logged after ``step`` (all of its rows when 0) and a line torn by a kill;
        the file is replaced atomically."""
        if not self.path.is_file():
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

    def record(self, record: Mapping[str, Any]) -> None:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        with open(self.path, "a", encoding="utf-8") as handle:
            handle.write(json.dumps({"time": round(time.time(), 3), **clean}) + "\n")


def build_jsonl(config: JsonlLoggerConfig) -> LoggerBuilder:
    return partial(JsonlLogger, config)


@hookimpl
def letsmap_loggers() -> list[PluginSpec]:
    return [
        spec(
            JsonlLoggerConfig,
            build_jsonl,
            "every record as one JSON line in metrics.jsonl",
            capabilities={"writes": "metrics.jsonl", "pictures": False},
        )
    ]
