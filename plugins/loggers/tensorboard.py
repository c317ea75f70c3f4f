"""The ``tensorboard`` logger: every scalar of every record and every picture as TensorBoard events under ``tb/``.

Tags: ``<stage>/<key>`` for training steps, ``<stage>/<event>/<key>`` for event records (``eval``,
``init_from``, ...), ``<stage>/pictures/<name>`` for pictures; the x axis is the record's ``step``
(0 for records without one). Needs the ``tensorboard`` extra; a recipe naming this logger without it
is refused when it is validated.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from letsmap.api import LoggerBuilder, PluginSpec, RunLogger, extra_installed, hookimpl, install_command, spec

EXTRA = "tensorboard"
FOLDER = "tb"
NOT_SCALARS = ("stage", "step", "event")


class TensorBoardLoggerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: Literal["tensorboard"] = "tensorboard"

    @model_validator(mode="after")
    def _installed(self) -> TensorBoardLoggerConfig:
        if not extra_installed("tensorboard"):
            raise ValueError(f"the tensorboard logger needs the tensorboard package: {install_command(EXTRA)}")
        return self


def scalar_tags(record: Mapping[str, Any]) -> dict[str, float]:
    """The record's numbers (not its stage, step, event, strings or flags) under their tags."""
    prefix = f"{record.get('stage', 'run')}/" + (f"{record['event']}/" if "event" in record else "")
    return {
        f"{prefix}{key}": float(value)
        for key, value in record.items()
        if key not in NOT_SCALARS and isinstance(value, int | float) and not isinstance(value, bool)
    }


class TensorBoardLogger(RunLogger):
    def __init__(self, config: TensorBoardLoggerConfig, root: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(root / FOLDER))

    def record(self, record: Mapping[str, Any]) -> None:
        step = int(record.get("step", 0))
        for tag, value in scalar_tags(record).items():
            self.writer.add_scalar(tag, value, global_step=step)

    def picture(self, stage: str, step: int, name: str, rgb: np.ndarray) -> None:
        self.writer.add_image(f"{stage}/pictures/{name}", rgb, global_step=step, dataformats="HWC")

    def close(self) -> None:
        self.writer.close()


def build_tensorboard(config: TensorBoardLoggerConfig) -> LoggerBuilder:
    return partial(TensorBoardLogger, config)


@hookimpl
def letsmap_loggers() -> list[PluginSpec]:
    return [
        spec(
            TensorBoardLoggerConfig,
            build_tensorboard,
            "scalars and pictures as TensorBoard event files under tb/",
            capabilities={"writes": f"{FOLDER}/", "pictures": True, "extra": EXTRA},
        )
    ]
