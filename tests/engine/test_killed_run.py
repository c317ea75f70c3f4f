"""A real `letsmap recipe run` stopped and killed by signals: locked while it lives, resumed cleanly after.

One process serves both checks (a process start is most of their cost): SIGSTOP freezes it past two
checkpoints, still holding its lock, and SIGKILL ends it without any clean-up code running.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from pathlib import Path

import pytest
from typer.testing import CliRunner

from letsmap import cli
from tests.engine.engine_fixtures import final_weights, letsmap_process, max_difference, tiny_real_run, wait_for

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


@pytest.mark.slow
def test_a_run_is_locked_while_it_lives_and_resumes_cleanly_after_sigkill(tmp_path: Path, tiny_cache: Path) -> None:
    out, runner = tmp_path / "killed", CliRunner()
    folder, lock = out / "checkpoints" / "pretrain", out / ".letsmap-lock"
    run = tiny_real_run(tiny_cache, *RECIPE, "--out", str(out))

    def logged_past_two_checkpoints() -> bool:
        steps = [r["step"] for r in _rows(out / "metrics.jsonl") if "loss" in r]
        files = _step_files(folder)
        return len(files) >= 2 and max(steps) > int(files[-1].stem.split("_")[1])

    trainer = letsmap_process(run, tmp_path)
    try:
        wait_for(logged_past_two_checkpoints, trainer)
        trainer.send_signal(signal.SIGSTOP)  # frozen mid-stage, its lock held
        run_id = (out / ".letsmap-run").read_text()
        for flag in ("--resume", "--overwrite"):
            refused = runner.invoke(cli.app, [*run, flag])
            assert refused.exit_code == 1 and f"in use by process {trainer.pid}" in refused.output, refused.output
        assert (out / ".letsmap-run").read_text() == run_id and trainer.poll() is None
    finally:
        trainer.kill()  # SIGKILL
        trainer.communicate()
    assert lock.read_text().strip() == str(trainer.pid)  # the lock file outlives its holder, the lock does not

    previous, latest = _step_files(folder)[-2:]
    latest.write_bytes(latest.read_bytes()[:-64])  # the newest checkpoint damaged (a disk that filled up, say)
    partial = folder / ".step_00000021.safetensors.tmp-4242"  # what a kill in the middle of a write leaves
    partial.write_bytes(b"half a checkpoint")
    resumed = runner.invoke(cli.app, [*run, "--resume"])
    assert resumed.exit_code == 0, resumed.output
    assert lock.read_text().strip() == str(os.getpid())  # taken over
    assert latest.name in resumed.output and f"resuming from {previous.name}" in resumed.output
    assert not partial.exists() and (folder / f"{latest.name}.damaged").is_file()
    rows = _rows(out / "metrics.jsonl")
    training = [r["step"] for r in rows if r["stage"] == "pretrain" and "loss" in r and "event" not in r]
    assert training == list(range(1, 25))  # each step once, though steps after the checkpoint ran twice
    resumes = [r for r in rows if r.get("event") == "resumed"]
    assert [r["step"] for r in resumes] == [int(previous.stem.split("_")[1])]
    assert resumes[0]["set_aside"] == [f"{latest.name}.damaged"] and resumes[0]["removed_partial_writes"]

    straight = tmp_path / "straight"
    assert runner.invoke(cli.app, tiny_real_run(tiny_cache, *RECIPE, "--out", str(straight))).exit_code == 0
    assert max_difference(final_weights(straight), final_weights(out)) == 0.0  # the kill changed nothing
