"""The BEV video: a 20-frame synthetic clip (the validation town) in, a side-by-side MP4 of 20 frames out."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands.context import plugins_loaded, set_autoload
from letsmap.data.formats.errors import DataFormatError
from letsmap.data.formats.video import video_info
from letsmap.deploy.predictor import torch_predictor
from letsmap.deploy.video import video_frame_size
from letsmap.palette import BEV_PALETTE

TINY_RECIPE = Path(__file__).parents[1] / "engine" / "tiny_real.toml"


def decoded_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


@pytest.mark.slow
def test_infer_on_a_20_frame_synthetic_clip_writes_20_side_by_side_frames(
    tiny_checkpoint: Path, tiny_world: list[str], tmp_path: Path
) -> None:
    set_autoload(False)
    runner = CliRunner()
    clip = tmp_path / "town.mp4"
    written = runner.invoke(cli.app, ["data", "clip", str(TINY_RECIPE), *(f"--set={o}" for o in tiny_world),
                                      "--out", str(clip)])  # fmt: skip
    assert written.exit_code == 0, written.output
    assert len(decoded_frames(clip)) == 20

    drive = tmp_path / "drive.mp4"
    inferred = runner.invoke(cli.app, ["infer", "--checkpoint", str(tiny_checkpoint), str(clip), "--out", str(drive)])
    assert inferred.exit_code == 0, inferred.output
    frames = decoded_frames(drive)
    rows, columns = video_frame_size((64, 96), (16, 16))  # the tiny recipe's image and BEV sizes
    assert (rows, columns) == (18 + 256, 2 * 384 + 256 + 120)
    assert len(frames) == 20 and all(frame.shape == (rows, columns, 3) for frame in frames)
    bev_rgb = frames[0][18:, 2 * 384 : 2 * 384 + 256, ::-1].reshape(-1, 3).astype(int)  # BGR -> RGB
    distance = np.abs(np.median(bev_rgb, axis=0) - BEV_PALETTE.astype(int)).max(axis=1)
    assert distance.min() <= 12  # the BEV panel is painted in the palette (MP4 compression blurs it a little)


def test_a_folder_of_frames_is_a_clip_and_a_clip_needs_a_video_out(tiny_checkpoint: Path, tmp_path: Path) -> None:
    set_autoload(False)
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for index in range(3):
        cv2.imwrite(str(folder / f"{index:04d}.png"), rng.integers(0, 255, (120, 200, 3), dtype=np.uint8))
    runner = CliRunner()
    refused = runner.invoke(cli.app, ["infer", "--checkpoint", str(tiny_checkpoint), str(folder), "--out", "bev"])
    assert refused.exit_code == 1 and "give --out a video file" in refused.output
    drive = tmp_path / "drive.mp4"
    inferred = runner.invoke(cli.app, ["infer", "--checkpoint", str(tiny_checkpoint), str(folder), "--out", str(drive)])
    assert inferred.exit_code == 0, inferred.output
    assert len(decoded_frames(drive)) == 3


def test_a_file_opencv_reads_no_frames_from_is_a_message_naming_it(tmp_path: Path) -> None:
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video")
    with pytest.raises(DataFormatError, match=r"broken\.mp4: OpenCV reads no frames from this video"):
        video_info(broken)


def test_a_video_frame_runs_the_encoder_once_for_both_panels(
    tiny_checkpoint: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    predictor = torch_predictor(tiny_checkpoint, plugins_loaded())
    camera = predictor.camera
    image = np.random.default_rng(0).random((3, camera.height, camera.width), dtype=np.float32)
    backbone, passes = predictor.model.backbone, []
    encoder_maps = backbone.encoder_maps
    monkeypatch.setattr(backbone, "encoder_maps", lambda *args: passes.append(1) or encoder_maps(*args))
    logits, depth = predictor.bev_and_depth(image, camera.intrinsics)
    assert len(passes) == 1
    monkeypatch.undo()
    assert np.allclose(logits, predictor.bev_logits(image, camera.intrinsics), atol=1e-6)
    alone = predictor.model.predict_depth_of(*predictor._inputs(image, camera.intrinsics))[0].numpy()
    assert depth is not None and depth.shape == (camera.height, camera.width)
    assert np.allclose(depth, alone, atol=1e-5)
