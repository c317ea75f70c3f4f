"""The logger slot: runtime.loggers picks where records go; tensorboard's events equal metrics.jsonl."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands.context import set_autoload
from letsmap.engine.loggers import RunLog
from letsmap.engine.runner import run_recipe
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe

TINY_RECIPE = Path(__file__).parents[1] / "engine" / "tiny_real.toml"
NOT_SCALARS = {"time", "stage", "step", "event"}
torch.set_num_threads(1)


def expected_scalars(records: list[dict]) -> dict[tuple[str, int], float | None]:
    """(tag, step) -> value of every number in metrics.jsonl, under the tags the tensorboard logger documents."""
    expected = {}
    for record in records:
        prefix = f"{record['stage']}/" + (f"{record['event']}/" if "event" in record else "")
        for key, value in record.items():
            if key in NOT_SCALARS or isinstance(value, str | bool | list | dict):
                continue
            expected[(prefix + key, int(record.get("step", 0)))] = value
    return expected


@pytest.mark.slow
def test_tensorboard_events_hold_every_scalar_of_metrics_jsonl_and_every_picture(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    plugins = load_plugins(autoload=False)
    overrides = [f'data.cache="{tmp_path / "cache"}"', 'runtime.loggers=["jsonl", "tensorboard"]',
                 "stages.0.steps=2", "stages.0.log_every=1", "stages.0.eval_every=1"]  # fmt: skip
    recipe = load_recipe(TINY_RECIPE, plugins.registry, overrides).recipe
    run_recipe(recipe, plugins, tmp_path / "run", show_progress=False)

    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    events = EventAccumulator(str(tmp_path / "run" / "tb"), size_guidance={"scalars": 0, "images": 0})
    events.Reload()
    logged = {(tag, e.step): e.value for tag in events.Tags()["scalars"] for e in events.Scalars(tag)}
    expected = expected_scalars(records)
    assert {"pretrain/loss", "pretrain/eval/val/pretext_loss", "finetune/eval/miou"} <= {t for t, _ in expected}
    assert logged.keys() == expected.keys()
    for key, value in expected.items():
        if value is None:  # a non-finite value: null in JSON
            assert not math.isfinite(logged[key]), key
        else:
            assert logged[key] == np.float32(value), key  # TensorBoard stores float32

    pictures = {(f"{png.parts[-3]}/pictures/{png.stem}", int(png.parts[-2].removeprefix("step_")))
                for png in (tmp_path / "run" / "pictures").glob("*/step_*/*.png")}  # fmt: skip
    drawn = {(tag, e.step) for tag in events.Tags()["images"] for e in events.Images(tag)}
    assert len(pictures) > 4 and drawn == pictures


def recipe_with_loggers(tmp_path: Path, loggers: str) -> Path:
    path = tmp_path / "recipe.toml"
    path.write_text(f'extends = "{TINY_RECIPE.as_posix()}"\n[runtime]\nloggers = {loggers}\n', encoding="utf-8")
    return path


def test_tensorboard_without_its_extra_is_refused_at_validation_with_the_install_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # as if it were not installed
    set_autoload(False)
    recipe = recipe_with_loggers(tmp_path, '["jsonl", "tensorboard"]')
    result = CliRunner().invoke(cli.app, ["recipe", "validate", str(recipe)])
    assert result.exit_code == 1
    assert "runtime.loggers.1:" in result.output and "pip install 'letsmap[tensorboard]'" in result.output


def test_an_unknown_logger_kind_is_named_with_the_valid_ones(tmp_path: Path) -> None:
    set_autoload(False)
    recipe = recipe_with_loggers(tmp_path, '["jsonl", "tensorbord"]')
    result = CliRunner().invoke(cli.app, ["recipe", "validate", str(recipe)])
    assert result.exit_code == 1
    assert "runtime.loggers.1.kind: unknown logger kind 'tensorbord'" in result.output
    assert "did you mean 'tensorboard'?" in result.output


def test_jsonl_alone_by_default_and_no_tb_folder(tmp_path: Path) -> None:
    plugins = load_plugins(autoload=False)
    recipe = load_recipe(TINY_RECIPE, plugins.registry, [f'data.cache="{tmp_path / "cache"}"']).recipe
    assert [logger.kind for logger in recipe.runtime.loggers] == ["jsonl"]
    log = RunLog.from_configs(plugins.registry, recipe.runtime.loggers)
    log.open(tmp_path)
    log.write({"stage": "pretrain", "step": 1, "loss": 0.5})
    log.pictures("pretrain", 1, {"0_input": np.zeros((4, 4, 3), dtype=np.uint8)})
    log.close()
    assert json.loads((tmp_path / "metrics.jsonl").read_text())["loss"] == 0.5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.jsonl"]
