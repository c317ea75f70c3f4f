"""The run folder through the CLI, on real files: what --overwrite may delete, and one process per run folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from engine_fixtures import letsmap_process, tiny_real_run, wait_for
from typer.testing import CliRunner

from letsmap import cli

runner = CliRunner()


def test_overwrite_deletes_only_a_marked_run_folder_of_run_entries(
    tmp_path: Path, tiny_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    project = tmp_path / "project"
    (project / ".git").mkdir(parents=True)
    (project / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (project / "recipe.json").write_text('{"mine": true}\n')  # the user's own file, not a run's
    monkeypatch.chdir(project)
    for out in (".", ".."):  # the working directory, a folder containing it
        refused = runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", out, "--overwrite"))
        assert refused.exit_code == 1 and "working directory" in refused.output, refused.output
    assert (project / ".git" / "HEAD").is_file() and (project / "recipe.json").read_text() == '{"mine": true}\n'

    run = project / "run"
    assert runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", "run")).exit_code == 0
    first_id = (run / ".letsmap-run").read_text()
    (run / "notes.txt").write_text("my notes")
    refused = runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", "run", "--overwrite"))
    assert refused.exit_code == 1 and "notes.txt" in refused.output, refused.output
    assert (run / "notes.txt").read_text() == "my notes" and (run / "checkpoints").is_dir()
    (run / "notes.txt").unlink()
    (run / ".metrics.jsonl.tmp-4242").write_text("")  # a run's own temporary file, left by a kill
    replaced = runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", "run", "--overwrite"))
    assert replaced.exit_code == 0, replaced.output
    assert (run / ".letsmap-run").read_text() != first_id and not (run / ".metrics.jsonl.tmp-4242").exists()

    lookalike = project / "lookalike"  # run entries, but no marker: not ours to delete
    (lookalike / "checkpoints").mkdir(parents=True)
    (lookalike / "recipe.json").write_text("{}")
    refused = runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", "lookalike", "--overwrite"))
    assert refused.exit_code == 1 and "not a LetsMap run folder" in refused.output, refused.output
    assert (lookalike / "checkpoints").is_dir() and (lookalike / "recipe.json").is_file()


def test_a_running_run_refuses_a_second_resume_or_overwrite_naming_its_pid(tmp_path: Path, tiny_cache: Path) -> None:
    out = tmp_path / "run"
    endless = ("--set=stages.0.steps=100000", "--out", str(out))
    holder = letsmap_process(tiny_real_run(tiny_cache, *endless), tmp_path)
    lock = out / ".letsmap-lock"
    try:
        training = out / "metrics.jsonl"  # written once the folder is prepared
        wait_for(lambda: training.is_file() and lock.read_text().strip() == str(holder.pid), holder)
        run_id = (out / ".letsmap-run").read_text()
        for flag in ("--resume", "--overwrite"):
            refused = runner.invoke(cli.app, tiny_real_run(tiny_cache, *endless, flag))
            assert refused.exit_code == 1 and f"in use by process {holder.pid}" in refused.output, refused.output
        assert holder.poll() is None and (out / ".letsmap-run").read_text() == run_id  # untouched, still training
    finally:
        holder.kill()  # SIGKILL: no clean-up code of the holder runs
        holder.communicate()
    assert lock.read_text().strip() == str(holder.pid)  # the file outlives its holder, the lock does not
    taken_over = runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", str(out), "--overwrite"))
    assert taken_over.exit_code == 0, taken_over.output
    assert lock.read_text().strip() == str(os.getpid())
