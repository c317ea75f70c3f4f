"""A run killed by SIGKILL resumes cleanly: partial writes gone, a damaged checkpoint skipped, steps logged once."""

from __future__ import annotations

import contextlib
import json
import signal
from pathlib import Path

from engine_fixtures import final_weights, letsmap_process, max_difference, tiny_real_run, wait_for
from typer.testing import CliRunner

from letsmap import cli

RECIPE = ("--set=stages.0.steps=24", "--set=stages.0.checkpoint_every=3", "--set=stages.0.log_every=1")


def _rows(metrics: Path) -> list[dict]:
    """The complete rows of metrics.jsonl (a line torn by the kill is skipped)."""
    rows = []
    for line in metrics.read_text().splitlines() if metrics.is_file() else []:
        with contextlib.suppress(json.JSONDecodeError):
            rows.append(json.loads(line))
    return rows


def _step_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("step_*.safetensors"))


def test_killed_run_resumes_from_the_last_intact_checkpoint_logging_each_step_once(
    tmp_path: Path, tiny_cache: Path
) -> None:
    out, runner = tmp_path / "killed", CliRunner()
    folder = out / "checkpoints" / "pretrain"

    def logged_past_two_checkpoints() -> bool:
        steps = [r["step"] for r in _rows(out / "metrics.jsonl") if "loss" in r]
        files = _step_files(folder)
        return len(files) >= 2 and max(steps) > int(files[-1].stem.split("_")[1])

    trainer = letsmap_process(tiny_real_run(tiny_cache, *RECIPE, "--out", str(out)), tmp_path)
    wait_for(logged_past_two_checkpoints, trainer)
    trainer.send_signal(signal.SIGKILL)
    trainer.communicate()
    previous, latest = _step_files(folder)[-2:]
    latest.write_bytes(latest.read_bytes()[:-64])  # the newest checkpoint damaged (a disk that filled up, say)
    partial = folder / ".step_00000021.safetensors.tmp-4242"  # what a kill in the middle of a write leaves
    partial.write_bytes(b"half a checkpoint")

    resumed = runner.invoke(cli.app, tiny_real_run(tiny_cache, *RECIPE, "--out", str(out), "--resume"))
    assert resumed.exit_code == 0, resumed.output
    assert f"{latest.name}" in resumed.output and f"resuming from {previous.name}" in resumed.output
    assert not partial.exists() and (folder / f"{latest.name}.damaged").is_file()
    rows = _rows(out / "metrics.jsonl")
    assert [r["step"] for r in rows if r["stage"] == "pretrain" and "loss" in r and "event" not in r] == list(
        range(1, 25)
    )
    resumes = [r for r in rows if r.get("event") == "resumed"]
    assert [r["step"] for r in resumes] == [int(previous.stem.split("_")[1])]
    assert resumes[0]["set_aside"] == [f"{latest.name}.damaged"] and resumes[0]["removed_partial_writes"]

    straight = tmp_path / "straight"
    assert runner.invoke(cli.app, tiny_real_run(tiny_cache, *RECIPE, "--out", str(straight))).exit_code == 0
    assert max_difference(final_weights(straight), final_weights(out)) == 0.0  # the kill changed nothing
