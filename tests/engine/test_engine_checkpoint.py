"""Checkpoints: exact round trip, atomic replacement, damage named by file, last-K pruning."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from letsmap.engine.checkpoint import CheckpointError, CheckpointFolder, load_checkpoint, save_checkpoint
from letsmap.engine.rng import capture_rng


def _written(path: Path) -> tuple[nn.Module, torch.optim.Optimizer]:
    model = nn.Sequential(nn.Linear(3, 4), nn.Linear(4, 2))
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1, momentum=0.9)
    model(torch.randn(5, 3)).sum().backward()
    optimizer.step()
    save_checkpoint(
        path, model.state_dict(), {"step": 7, "recipe": {"name": "x"}}, optimizer.state_dict(), capture_rng()
    )
    return model, optimizer


def test_round_trip_is_exact(tmp_path: Path) -> None:
    model, optimizer = _written(tmp_path / "c.safetensors")
    ck = load_checkpoint(tmp_path / "c.safetensors")
    assert ck.meta["step"] == 7 and ck.meta["recipe"] == {"name": "x"}
    for key, value in model.state_dict().items():
        assert torch.equal(ck.model[key], value)
    restored = torch.optim.SGD(model.parameters(), lr=0.5, momentum=0.9)
    restored.load_state_dict(ck.optimizer)
    assert restored.param_groups[0]["lr"] == 0.1
    for a, b in zip(restored.state.values(), optimizer.state.values(), strict=True):
        assert torch.equal(a["momentum_buffer"], b["momentum_buffer"])
    assert set(ck.rng) >= {"torch", "python", "numpy"}
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind


def test_truncated_checkpoint_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "cut.safetensors"
    _written(path)
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(CheckpointError, match="cut.safetensors"):
        load_checkpoint(path)


def test_corrupted_bytes_are_caught_by_the_checksum(tmp_path: Path) -> None:
    path = tmp_path / "flipped.safetensors"
    _written(path)
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF  # inside the tensor data, the header stays readable
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"flipped\.safetensors.*checksum"):
        load_checkpoint(path)


def test_garbage_file_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "junk.safetensors"
    path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="junk.safetensors"):
        load_checkpoint(path)


def test_folder_keeps_the_last_k(tmp_path: Path) -> None:
    folder = CheckpointFolder(tmp_path, keep_last=2)
    for step in (2, 4, 6):
        save_checkpoint(folder.step_path(step), {"w": torch.zeros(1)}, {"step": step})
        folder.prune()
    assert folder.steps() == [4, 6]
    assert folder.latest() == folder.step_path(6)


def test_one_edited_byte_of_the_metadata_is_caught_by_the_checksum(tmp_path: Path) -> None:
    path = tmp_path / "edited.safetensors"
    _written(path)
    data = path.read_bytes()
    header_end = 8 + int.from_bytes(data[:8], "little")  # safetensors: u64 header length, JSON header, tensors
    recorded = b'\\"step\\": 7'  # the metadata is a JSON string inside the JSON header
    assert data[:header_end].count(recorded) == 1
    path.write_bytes(data.replace(recorded, b'\\"step\\": 8'))  # still valid JSON, one byte changed
    with pytest.raises(CheckpointError, match=r"edited\.safetensors: the metadata does not match its checksum"):
        load_checkpoint(path)
