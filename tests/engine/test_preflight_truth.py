"""A stage whose pretext needs a truth its data is configured without is refused before it trains, naming both."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from letsmap.data.batch import Sample
from letsmap.engine.preflight import missing_truth
from letsmap.plugin_manager import load_plugins


def _sample(fv_window: torch.Tensor | None) -> Sample:
    return Sample(
        images=torch.zeros(2, 1, 3, 4, 6),
        intrinsics=torch.eye(3)[None],
        cam_to_ego=torch.eye(4)[None],
        ego_poses=torch.eye(4, dtype=torch.float64)[None, None].repeat(2, 1, 1, 1),
        sample_id="s;0000000000",
        depth=torch.ones(2, 1, 4, 6),
        fv_window=fv_window,
    )


def test_a_pretext_reading_fv_classes_of_every_frame_needs_windows_that_carry_them() -> None:
    registry = load_plugins(autoload=False).registry
    pretext = registry.spec("pretext", "skyeye_fv").config()
    stage = SimpleNamespace(pretext=[pretext])
    assert missing_truth(2, stage, _sample(torch.zeros(2, 4, 6, dtype=torch.uint8)), registry, "synthetic") == []
    assert missing_truth(2, stage, _sample(None), registry, "synthetic") == [
        "stages.2.pretext.0 ('skyeye_fv') needs fv_window truth, but the windows of data ('synthetic') carry none "
        "as configured (is data.fv_window off?)"
    ]
