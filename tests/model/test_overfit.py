"""Done-means 1 and 2: on the fixed street batch the pretext losses fall and the rendered depth improves;
the photometric loss separates the true depth from a depth 20 % off."""

from __future__ import annotations

import pytest
import torch

from letsmap.data.batch import Batch
from letsmap.geometry.camera import pixel_grid
from letsmap.model import LetsMapModel, build_model, build_pretexts
from letsmap.parts import PretextTask, run_pretexts
from letsmap.registry import Registry
from tests.model.scene import street_batch
from tests.model.tiny import model_section, pretext_config

# T-MAE reconstructs through the voxel grid: it needs a finer grid and more width than the shape tests.
WIDER = {"semantic": {"adapter": {"kind": "masked_conv", "width": 32}}, "heads": {"rgb": {"kind": "rgb", "hidden": 64}}}


def _depth_abs_rel(model: LetsMapModel, batch: Batch) -> float:
    with torch.no_grad():
        depth = model.predict_depth(batch)  # [B, H, W]
    truth = batch.depth[:, 0, 0]
    return ((depth - truth).abs() / truth).mean().item()


def _losses(model: LetsMapModel, batch: Batch, tasks: list[PretextTask]) -> list[float]:
    """Every task's loss on the first of the training draws (patches, jitter, mask): overfitting, not generalising."""
    torch.manual_seed(0)
    with torch.no_grad():
        return [out.loss.item() for out in run_pretexts(model, tasks, batch)]


def _overfit(model: LetsMapModel, batch: Batch, tasks: list[PretextTask], steps: int, lr: float) -> None:
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(trainable, lr=lr)
    for step in range(steps):
        torch.manual_seed(step % 2)  # two fixed draws of patches and masks, cycled
        loss = sum(out.loss for out in run_pretexts(model, tasks, batch))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()


@pytest.mark.slow
def test_pretraining_losses_halve_and_depth_improves(registry: Registry) -> None:
    torch.manual_seed(0)
    batch = street_batch(steps=2)
    finer = {"x_range": [-8.0, 8.0], "y_range": [-6.0, 2.0], "z_range": [0.0, 16.0], "voxel_size": 0.5}
    model = build_model(model_section(registry, voxel_grid=finer, **WIDER), registry)
    model.train()
    tasks = build_pretexts(
        [
            pretext_config(registry, {"kind": "photometric", "num_patches": 16}),
            pretext_config(registry, {"kind": "tmae", "mask_patch": 32}),
        ],
        registry,
    )
    before, depth_before = _losses(model, batch, tasks), _depth_abs_rel(model, batch)
    _overfit(model, batch, tasks, steps=150, lr=1e-2)
    after, depth_after = _losses(model, batch, tasks), _depth_abs_rel(model, batch)
    report = f"losses {before} -> {after}, depth abs rel {depth_before:.3f} -> {depth_after:.3f}"
    for first, last in zip(before, after, strict=True):
        assert last < 0.5 * first, report
    assert depth_after < 0.75 * depth_before, report


@pytest.mark.slow
def test_bev_cross_entropy_halves(registry: Registry, street: Batch) -> None:
    torch.manual_seed(0)
    model = build_model(model_section(registry), registry)
    model.set_mode("finetune")
    model.train()
    tasks = build_pretexts([pretext_config(registry, {"kind": "bev_ce", "ohem": 0.5})], registry)
    (before,) = _losses(model, street, tasks)
    _overfit(model, street, tasks, steps=60, lr=5e-3)
    (after,) = _losses(model, street, tasks)
    assert after < 0.5 * before, f"bev_ce: {before:.4f} -> {after:.4f}"


@pytest.mark.slow
def test_photometric_loss_prefers_the_true_depth(registry: Registry, street: Batch) -> None:
    batch_size, _, _, height, width = street.shape
    uv = pixel_grid(height, width).reshape(1, -1, 2)
    truth = street.depth[:, 0, 0].reshape(batch_size, -1)
    forward_only = {"inverse": False, "forward": True}
    for options in (
        {},
        {"ssim_weight": 0.85, "auto_mask": True},
        {"forward": True},
        forward_only,
        {**forward_only, "forward_occlusion": "soft"},
    ):
        task = build_pretexts([pretext_config(registry, {"kind": "photometric", **options})], registry)[0]
        exact = task.loss_from_depth(street, uv, truth).loss.item()
        for scale in (0.8, 1.2):
            off = task.loss_from_depth(street, uv, truth * scale).loss.item()
            assert off > 3 * exact, f"{options}: true depth {exact:.4f}, x{scale} {off:.4f}"


@pytest.mark.slow
def test_supervised_depth_overfits_the_street(registry: Registry, street: Batch) -> None:
    """The capacity rung: backbone + BiFPN + field + renderer can fit depth (AbsRel < 0.05) when told it."""
    torch.manual_seed(0)
    field = {"kind": "density", "hidden": 32, "near": 1.0, "far": 40.0, "samples_per_ray": 32, "spacing": "log",
             "distance_code": "log"}
    geometric = {"adapter": {"kind": "bifpn", "width": 16, "repeats": 1}, "field": field}
    backbone = {"kind": "resnet", "variant": "tiny", "frozen": False}
    model = build_model(model_section(registry, backbone=backbone, geometric=geometric), registry)
    model.train()
    tasks = build_pretexts([pretext_config(registry, {"kind": "depth_supervised", "rays": 2048})], registry)
    before = _depth_abs_rel(model, street)
    _overfit(model, street, tasks, steps=400, lr=5e-3)
    model.eval()
    after = _depth_abs_rel(model, street)
    assert after < 0.05, f"supervised depth: abs rel {before:.3f} -> {after:.3f}"
