"""``letsmap data synth`` / ``preview`` end to end at a tiny size."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest
from typer.testing import CliRunner

from letsmap.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_synth_then_preview_writes_the_layout_and_a_mosaic(tmp_path: Path) -> None:
    out = tmp_path / "world"
    result = runner.invoke(app, ["data", "synth", str(out), "--sequences", "2", "--frames", "4", "--size", "24x80"])
    assert result.exit_code == 0, result.output
    images = sorted((out / "kitti360" / "data_2d_raw").glob("*/image_00/data_rect/*.png"))
    assert len(images) == 8
    assert any((out / "kitti360_bev" / "bev_msk" / "bev_ortho").glob("*.png"))
    png = tmp_path / "preview.png"
    result = runner.invoke(app, ["data", "preview", str(out), "--out", str(png), "--timesteps", "2", "--stride", "2"])
    assert result.exit_code == 0, result.output
    mosaic = cv2.imread(str(png))
    assert mosaic is not None and mosaic.shape[0] >= 2 * 2 * 24  # two bands of images over depths
    again = runner.invoke(app, ["data", "synth", str(out), "--frames", "4"])
    assert again.exit_code == 1 and "exists already" in again.output


def test_synth_rejects_a_bad_size(tmp_path: Path) -> None:
    result = runner.invoke(app, ["data", "synth", str(tmp_path / "w"), "--size", "big"])
    assert result.exit_code != 0 and "expected HxW" in result.output
