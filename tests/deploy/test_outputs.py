"""Deploy outputs never destroy inputs: --out equal to an input, or an unrelated existing file, is refused
before any work; a failure mid-way leaves nothing at --out (issue: reliability, third round)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands.context import set_autoload
from letsmap.data.formats.video import VideoFile

FRAME = (120, 200, 3)


def frames_folder(folder: Path, count: int = 3) -> Path:
    folder.mkdir()
    rng = np.random.default_rng(0)
    for index in range(count):
        cv2.imwrite(str(folder / f"{index:04d}.png"), rng.integers(0, 255, FRAME, dtype=np.uint8))
    return folder


def frame_count(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.read()[0]:
        count += 1
    capture.release()
    return count


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name)


def test_a_video_written_in_a_failing_block_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "clip.mp4"
    with pytest.raises(RuntimeError, match="frame 2"), VideoFile(target, 10.0) as video:
        video.write(np.zeros(FRAME, dtype=np.uint8))
        raise RuntimeError("frame 2 is unreadable")
    assert not target.exists() and leftovers(tmp_path) == []
    with VideoFile(target, 10.0) as video:
        for _ in range(2):
            video.write(np.zeros(FRAME, dtype=np.uint8))
    assert frame_count(target) == 2 and leftovers(tmp_path) == []


@pytest.mark.slow
def test_infer_refuses_to_write_the_clip_it_reads(tiny_checkpoint: Path, tmp_path: Path) -> None:
    set_autoload(False)
    clip = tmp_path / "clip.mp4"
    with VideoFile(clip, 10.0) as video:
        for _ in range(5):
            video.write(np.zeros(FRAME, dtype=np.uint8))
    runner = CliRunner()
    refused = runner.invoke(cli.app, ["infer", "--checkpoint", str(tiny_checkpoint), str(clip), "--out", str(clip)])
    assert refused.exit_code == 1 and "is also an input" in refused.output and "Traceback" not in refused.output
    assert frame_count(clip) == 5


@pytest.mark.slow
def test_infer_replaces_an_existing_video_only_with_overwrite(tiny_checkpoint: Path, tmp_path: Path) -> None:
    set_autoload(False)
    folder = frames_folder(tmp_path / "frames")
    drive = tmp_path / "drive.mp4"
    drive.write_bytes(b"someone else's video")
    runner = CliRunner()
    base = ["infer", "--checkpoint", str(tiny_checkpoint), str(folder), "--out", str(drive)]
    refused = runner.invoke(cli.app, base)
    assert refused.exit_code == 1 and "pass --overwrite" in refused.output
    assert drive.read_bytes() == b"someone else's video"
    replaced = runner.invoke(cli.app, [*base, "--overwrite"])
    assert replaced.exit_code == 0, replaced.output
    assert frame_count(drive) == 3


@pytest.mark.slow
def test_a_corrupt_frame_mid_folder_leaves_no_partial_video(tiny_checkpoint: Path, tmp_path: Path) -> None:
    set_autoload(False)
    folder = frames_folder(tmp_path / "frames")
    (folder / "0001.png").write_bytes(b"not a png")
    drive = tmp_path / "drive.mp4"
    result = CliRunner().invoke(cli.app, ["infer", "--checkpoint", str(tiny_checkpoint), str(folder),
                                          "--out", str(drive)])  # fmt: skip
    assert result.exit_code == 1 and "0001.png" in result.output
    assert not drive.exists() and leftovers(tmp_path) == []


@pytest.mark.slow
def test_export_refuses_its_own_checkpoint_and_an_unrelated_file(tiny_checkpoint: Path, tmp_path: Path) -> None:
    pytest.importorskip("onnx")
    set_autoload(False)
    runner = CliRunner()
    before = tiny_checkpoint.read_bytes()
    onto_input = runner.invoke(cli.app, ["export", "--checkpoint", str(tiny_checkpoint), "--out", str(tiny_checkpoint)])
    assert onto_input.exit_code == 1 and "is also an input" in onto_input.output
    assert tiny_checkpoint.read_bytes() == before
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes")
    onto_notes = runner.invoke(cli.app, ["export", "--checkpoint", str(tiny_checkpoint), "--out", str(notes)])
    assert onto_notes.exit_code == 1 and "was not written by this command" in onto_notes.output
    assert notes.read_text() == "my notes"
