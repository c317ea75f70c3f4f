"""A stage whose pretext needs a truth or more images than its windows carry is refused before it trains."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from pydantic import ValidationError

from letsmap.data.batch import Sample
from letsmap.engine.preflight import window_problems
from letsmap.plugin_manager import load_plugins


def _sample(fv_window: torch.Tensor | None, timesteps: int = 2) -> Sample:
    return Sample(
        images=torch.zeros(timesteps, 1, 3, 4, 6),
        intrinsics=torch.eye(3)[None],
        cam_to_ego=torch.eye(4)[None],
        ego_poses=torch.eye(4, dtype=torch.float64)[None, None].repeat(timesteps, 1, 1, 1),
        sample_id="s;0000000000",
        depth=torch.ones(timesteps, 1, 4, 6),
        fv_window=fv_window,
    )


def test_a_pretext_reading_fv_classes_of_every_frame_needs_windows_that_carry_them() -> None:
    registry = load_plugins(autoload=False).registry
    pretext = registry.spec("pretext", "skyeye_fv").config()
    stage = SimpleNamespace(pretext=[pretext])
    assert window_problems(2, stage, _sample(torch.zeros(2, 4, 6, dtype=torch.uint8)), registry, "synthetic") == []
    assert window_problems(2, stage, _sample(None), registry, "synthetic") == [
        "stages.2.pretext.0 ('skyeye_fv') needs fv_window truth, but the windows of data ('synthetic') carry none "
        "as configured (is data.fv_window off?)"
    ]


def test_a_loss_between_views_needs_windows_of_two_images_not_single_labelled_frames() -> None:
    registry = load_plugins(autoload=False).registry
    stage = SimpleNamespace(pretext=[registry.spec("pretext", "photometric").config()])
    assert window_problems(1, stage, _sample(None), registry, "kitti360") == []
    assert window_problems(1, stage, _sample(None, timesteps=1), registry, "kitti360") == [
        "stages.1.pretext.0 ('photometric') needs windows of 2 images, but this stage's hold 1 (data.cameras x "
        "data.timesteps; stages.1.labels.pool = 'frames' gives single frames)"
    ]


def test_tmae_that_masks_nothing_needs_a_later_frame_to_reconstruct() -> None:
    registry = load_plugins(autoload=False).registry
    spec = registry.spec("pretext", "tmae")
    unmasked = SimpleNamespace(pretext=[spec.config(mask_ratio=0.0, mask_patch=2)])
    assert window_problems(0, unmasked, _sample(None), registry, "synthetic") == []
    assert window_problems(0, unmasked, _sample(None, timesteps=1), registry, "synthetic") == [
        "stages.0.pretext.0 ('tmae') needs windows of 2 timesteps as configured, but this stage's hold 1 "
        "(data.timesteps)"
    ]
    masked = SimpleNamespace(pretext=[spec.config(mask_ratio=0.75, mask_patch=2)])  # t0's masked patches: supervised
    assert window_problems(0, masked, _sample(None, timesteps=1), registry, "synthetic") == []


def test_tmae_refuses_to_reconstruct_only_an_unmasked_t0() -> None:
    spec = load_plugins(autoload=False).registry.spec("pretext", "tmae")
    with pytest.raises(ValidationError, match="mask_ratio = 0 with timesteps = 1 reconstructs nothing"):
        spec.config(mask_ratio=0.0, timesteps=1)
    assert spec.config(mask_ratio=0.0, timesteps=2).timesteps == 2


def test_tmae_refuses_images_its_mask_patches_do_not_tile_or_a_ratio_that_hides_no_patch() -> None:
    registry = load_plugins(autoload=False).registry
    spec = registry.spec("pretext", "tmae")

    def problems(**settings: float) -> list[str]:
        return window_problems(0, SimpleNamespace(pretext=[spec.config(**settings)]), _sample(None), registry, "x")

    assert problems(mask_patch=2, mask_ratio=0.5) == []  # 4x6 images: 6 patches, 3 hidden
    assert problems(mask_patch=2, mask_ratio=0.0) == []  # nothing masked, as asked
    assert problems(mask_patch=2, mask_ratio=0.05) == [
        "stages.0.pretext.0 ('tmae'): mask_ratio 0.05 hides none of the 6 mask patches of a 4x6 image "
        "(mask_patch 2): raise it above 0.0833, or set 0 to mask nothing"
    ]
    assert problems(mask_patch=2, mask_ratio=1 / 12)  # round(0.5) is 0: exactly half a patch hides none
    assert problems(mask_patch=2, mask_ratio=0.0834) == []  # just above: one of the 6
    assert problems(mask_patch=4, mask_ratio=0.5) == [
        "stages.0.pretext.0 ('tmae'): image size 4x6 must be a multiple of mask_patch 4"
    ]
