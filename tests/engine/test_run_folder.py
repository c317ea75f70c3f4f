"""What --overwrite may delete, through the CLI on real files (the lock: test_killed_run.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from letsmap import cli
from tests.engine.engine_fixtures import tiny_real_run

runner = CliRunner()


@pytest.mark.slow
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

