"""Full disks and read-only checkpoint folders: one message naming the file, nothing half-written left.

A test cannot fill a disk or (as root) make a folder read-only, so the lowest call fails as the operating
system makes it fail: safetensors' SafetensorError for a file over the disk's or the quota's limit,
PermissionError for a folder that cannot be changed.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from safetensors import SafetensorError

from letsmap.engine import checkpoint as checkpoint_module
from letsmap.engine.checkpoint import CheckpointError
from letsmap.engine.runner import RunControls, run_recipe
from letsmap.engine.stage_loop import RunInterrupted
from tests.engine import toy_engine
from tests.engine.engine_fixtures import toy_plugins, toy_recipe


def run(out: Path, *overrides: str, **options: object) -> dict:
    plugins = toy_plugins()
    recipe = toy_recipe(plugins, "stages.0.checkpoint_every=2", *overrides)
    return run_recipe(recipe, plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False, **options)


def test_a_full_disk_while_saving_a_checkpoint_is_one_message_naming_it(tmp_path: Path, monkeypatch) -> None:
    def full(tensors: object, filename: str, metadata: object) -> None:
        Path(filename).write_bytes(b"half")  # what a full disk leaves before it fails
        raise SafetensorError("Error while serializing: I/O error: File too large (os error 27)")

    monkeypatch.setattr(checkpoint_module, "save_file", full)
    out = tmp_path / "run"
    with pytest.raises(CheckpointError) as info:
        run(out)
    message = str(info.value)
    assert "step_00000002.safetensors: cannot write it" in message and "File too large" in message
    assert "disk full, or folder read-only?" in message
    assert list((out / "checkpoints" / "pretrain").iterdir()) == []  # no temporary file stays behind


def test_a_read_only_checkpoint_folder_on_resume_is_one_message_naming_the_file(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "run"
    controls = RunControls()
    controls.on_step = lambda stage, done: controls.stop.set() if done == 3 else None
    with pytest.raises(RunInterrupted):
        run(out, controls=controls)
    folder = out / "checkpoints" / "pretrain"
    (folder / "step_00000003.safetensors").write_bytes(b"damaged")  # resuming sets it aside: a rename

    def read_only(source: object, target: object) -> None:
        raise PermissionError(13, "Operation not permitted", str(source))

    monkeypatch.setattr(os, "replace", read_only)
    with pytest.raises(CheckpointError, match=r"step_00000003.safetensors.damaged: cannot write it \(\[Errno 13\]"):
        run(out, resume=True)
    monkeypatch.undo()
    assert sorted(p.name for p in folder.iterdir()) == ["step_00000002.safetensors", "step_00000003.safetensors"]
