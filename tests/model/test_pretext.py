"""T-MAE's mask and pixel normalisation, the mode switch that turns masking off, BEV CE's weights and OHEM."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from letsmap.builtins.pretext.bev_ce import BevCrossEntropy, BevCrossEntropyConfig
from letsmap.builtins.pretext.depth_supervised import draw_supervised_pixels
from letsmap.builtins.pretext.photometric import (
    edge_aware_smoothness,
    gaussian_blur,
    weight_distortion,
    whole_windows,
)
from letsmap.builtins.pretext.tmae import TemporalMae, TmaeConfig, patch_statistics, random_patch_mask
from letsmap.data.batch import Batch
from letsmap.model import build_model, build_pretexts
from letsmap.parts import BevPrediction, ModelOutputs, Reconstruction, run_pretexts
from letsmap.registry import Registry
from tests.model.tiny import model_section, pretext_config


def test_mask_hides_whole_patches_at_the_requested_ratio() -> None:
    mask = random_patch_mask(3, 56, 112, patch=28, ratio=0.75, granularity=14, device=torch.device("cpu"))
    assert mask.shape == (3, 4, 8) and mask.dtype == torch.bool
    cells = mask.reshape(3, 2, 2, 4, 2).permute(0, 1, 3, 2, 4).reshape(3, 2, 4, 4)  # 2x2 cells per patch
    assert (cells.all(-1) | ~cells.any(-1)).all()  # a patch is hidden entirely or not at all
    assert (cells.all(-1).sum(dim=(1, 2)) == 6).all()  # round(0.75 * 8) patches per image


def test_patch_statistics_match_a_direct_computation() -> None:
    images = torch.rand(2, 3, 8, 12)
    mean, std = patch_statistics(images, 4, eps=1e-6)
    patch = images[1, :, 4:8, 8:12]
    assert torch.allclose(mean[1, 0, 5, 9], patch.mean())
    assert torch.allclose(std[1, 0, 4, 8], (patch.var(unbiased=False) + 1e-6).sqrt(), atol=1e-6)


@pytest.mark.parametrize("target", ["patch_normalised", "pixels"])
def test_a_tmae_target_maps_back_to_the_pixels_it_came_from(target: str) -> None:
    tmae = TemporalMae(TmaeConfig(mask_patch=4, target=target))
    images = torch.rand(2, 3, 8, 12)
    wanted = tmae.target_of(images)
    assert torch.allclose(tmae.pixels_of(wanted, images), images, atol=1e-5)
    patch_means = F.avg_pool2d(wanted.mean(1, keepdim=True), 4)
    if target == "pixels":
        assert torch.equal(wanted, images)  # each patch keeps its own colour: the target says road or wall
    else:
        assert patch_means.abs().max() < 1e-5  # every patch's mean colour is gone from the target


@pytest.mark.parametrize("target", ["patch_normalised", "pixels"])
def test_tmae_scores_its_reconstruction_against_the_target_it_is_set_to(
    street: Batch, target: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    tmae = TemporalMae(TmaeConfig(mask_patch=32, target=target))
    opposite = "pixels" if target == "patch_normalised" else "patch_normalised"
    other = TemporalMae(TmaeConfig(mask_patch=32, target=opposite))
    images = street.images[:, :, 0]  # [B, T, 3, H, W] camera 0
    covered = torch.ones(*images.shape[:2], 1, *images.shape[-2:], dtype=torch.bool)
    mask = torch.ones(images.shape[0], images.shape[-2] // 32, images.shape[-1] // 32, dtype=torch.bool)
    outputs = SimpleNamespace(mask=mask)
    for predictor, exact in ((tmae, True), (other, False)):
        predicted = torch.stack([predictor.target_of(images[:, t]) for t in range(images.shape[1])], 1)
        monkeypatch.setattr(tmae, "reconstruct", lambda *_, p=predicted: Reconstruction(images=p, covered=covered))
        scored = tmae(outputs, street)
        assert (scored.loss < 1e-8) == exact  # only its own target scores zero
        last = images.shape[1] - 1  # the latest frame and its reconstruction are drawn beside t0's
        assert torch.equal(scored.visuals[f"t{last}"], images[:, last])
        assert torch.allclose(scored.visuals[f"t{last}_reconstruction"], images[:, last], atol=1e-5) == exact


def test_tmae_refuses_to_mask_in_finetuning_and_checks_the_patch(registry: Registry, street: Batch) -> None:
    model = build_model(model_section(registry), registry)
    tmae = build_pretexts([pretext_config(registry, {"kind": "tmae", "mask_patch": 32})], registry)[0]
    model.set_mode("finetune")
    with pytest.raises(ValueError, match="masking is off in finetuning"):
        run_pretexts(model, [tmae], street)
    model.set_mode("pretrain")
    odd = build_pretexts([pretext_config(registry, {"kind": "tmae", "mask_patch": 28})], registry)[0]
    with pytest.raises(ValueError, match="multiple of the backbone's mask granularity 32"):
        run_pretexts(model, [odd], street)
    with pytest.raises(ValueError, match=r"\['tmae', 'tmae'\] each mask the image"):
        run_pretexts(model, [tmae, tmae], street)


def test_tmae_refuses_at_run_time_a_mask_ratio_that_hides_no_patch(registry: Registry, street: Batch) -> None:
    model = build_model(model_section(registry), registry)
    sparse = build_pretexts([pretext_config(registry, {"kind": "tmae", "mask_patch": 32, "mask_ratio": 0.001})],
                            registry)[0]  # fmt: skip
    with pytest.raises(ValueError, match="tmae: mask_ratio 0.001 hides none of the"):
        run_pretexts(model, [sparse], street)


def test_gaussian_blur_keeps_constants_and_mass_and_sigma_zero_is_identity() -> None:
    images = torch.rand(2, 3, 3, 12, 16)
    assert gaussian_blur(images, 0.0) is images
    torch.testing.assert_close(gaussian_blur(torch.full((1, 3, 8, 8), 0.3), 2.0), torch.full((1, 3, 8, 8), 0.3))
    impulse = torch.zeros(1, 1, 21, 21)
    impulse[0, 0, 10, 10] = 1.0
    blurred = gaussian_blur(impulse, 1.5)
    assert abs(blurred.sum().item() - 1.0) < 1e-5 and blurred[0, 0, 10, 10] < 0.1


def test_edge_aware_smoothness_is_zero_for_a_flat_depth_and_damped_at_image_edges() -> None:
    colours = torch.zeros(1, 1, 4, 4, 3)
    assert edge_aware_smoothness(torch.full((1, 1, 4, 4), 7.0), colours) == 0
    step = torch.ones(1, 1, 4, 4)
    step[..., 2:] = 2.0  # a depth edge between columns 1 and 2
    edge = colours.clone()
    edge[..., 2:, :] = 1.0  # an image edge at the same place
    assert edge_aware_smoothness(step, edge) < 0.5 * edge_aware_smoothness(step, colours)


def test_weight_distortion_grows_with_the_spread_of_a_rays_weight_not_with_its_depth() -> None:
    depths = torch.tensor([2.0, 4.0, 8.0, 16.0, 32.0])[None, None]  # [1, 1, S], evenly spaced in log depth
    one = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0])[None, None]
    near = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0])[None, None]
    two = torch.tensor([0.0, 0.5, 0.0, 0.5, 0.0])[None, None]
    far_apart = torch.tensor([0.5, 0.0, 0.0, 0.0, 0.5])[None, None]
    torch.testing.assert_close(weight_distortion(one, depths), weight_distortion(near, depths))  # only the spread
    torch.testing.assert_close(weight_distortion(one, depths), weight_distortion(one, 3 * depths))  # scale-free
    assert weight_distortion(one, depths) < weight_distortion(two, depths) < weight_distortion(far_apart, depths)


def test_whole_windows_drops_the_border_ring_of_a_patch() -> None:
    rendered = torch.zeros(1, 1, 6, 6, dtype=torch.bool)
    rendered[..., 1:5, 1:5] = True
    expected = torch.zeros_like(rendered)
    expected[..., 2:4, 2:4] = True
    assert torch.equal(whole_windows(rendered), expected)


def test_supervised_pixels_are_drawn_only_where_truth_is_in_range() -> None:
    truth = torch.zeros(2, 4, 5)
    truth[0, 1, 2], truth[0, 3, 4], truth[0, 0, 0] = 5.0, 10.0, 90.0  # 90 m: beyond far
    uv, valid = draw_supervised_pixels(truth, near=1.0, far=40.0, count=64)
    assert uv.shape == (2, 64, 2) and valid[0].all() and not valid[1].any()  # image 1 has no truth
    picked = {(int(u), int(v)) for u, v in uv[0]}
    assert picked == {(2, 1), (4, 3)}


def test_bev_ce_weights_each_pixel_by_its_class_and_ohem_keeps_the_hardest_share() -> None:
    """Uniform logits: every labelled pixel costs ln 2, times its class weight (1 or 3); 255 is ignored."""
    outputs = ModelOutputs(heads={"bev": lambda voxels: BevPrediction(logits=torch.zeros(1, 2, 1, 4))})
    batch = SimpleNamespace(bev=torch.tensor([[[0, 1, 255, 0]]]), sample_ids=["a"])
    weighted = BevCrossEntropy(BevCrossEntropyConfig(class_weights=[1.0, 3.0]))
    assert math.isclose(weighted(outputs, batch).loss.item(), 5 * math.log(2) / 3, rel_tol=1e-6)
    hardest = BevCrossEntropy(BevCrossEntropyConfig(class_weights=[1.0, 3.0], ohem=0.5))
    assert math.isclose(hardest(outputs, batch).loss.item(), 3 * math.log(2), rel_tol=1e-6)  # top 1 of 3


def test_bev_ce_skyeye_preset_is_skyeyes_eight_kitti360_weights() -> None:
    weights = BevCrossEntropyConfig(class_weights="skyeye_kitti360").weights()
    assert weights is not None and len(weights) == 8 and weights[4] == 29.7894  # person
