"""The signal rung of the depth ladder on a generated world: the photometric loss is lowest at the true
depth (scans of 0.25x-4x the truth and a constant far depth); a free depth map optimised with the
inverse warp moves towards the truth; the forward warp's soft z-buffer gradient drives it away."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from letsmap.builtins.datasets.synthetic import SyntheticConfig, build_synthetic
from letsmap.builtins.pretext.photometric import PhotometricConfig, PhotometricLoss
from letsmap.data.batch import Batch, collate
from letsmap.geometry.camera import pixel_grid
from tests.synthetic.tiny_world import tiny_options

FAR = 40.0
INVERSE = PhotometricConfig()
INVERSE_SSIM = PhotometricConfig(ssim_weight=0.85)
FORWARD = PhotometricConfig(inverse=False, forward=True)
FORWARD_SOFT = PhotometricConfig(inverse=False, forward=True, forward_occlusion="soft")


@pytest.fixture(scope="module")
def window(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    """Two windows of the stereo pair over three frames, 64x192, with exact depth."""
    world = tiny_options(frames=5, height=64, width=192)
    config = SyntheticConfig(
        cache=Path(tmp_path_factory.mktemp("signal")), world=world, cameras=["image_00", "image_01"],
        timesteps=[0, 1, 2], depth=True,
    )  # fmt: skip
    source = build_synthetic(config)
    return collate([source.window(i) for i in source.ids("train")[:2]])


def _all_pixels(batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixel centres ``[B, HW, 2]``, the true depth ``[B, HW]`` (sky -> far) and where truth exists."""
    batch_size, _, _, height, width = batch.shape
    uv = pixel_grid(height, width).reshape(1, -1, 2).expand(batch_size, -1, -1)
    truth = batch.depth[:, 0, 0].reshape(batch_size, -1)
    known = (truth > 0) & (truth < FAR)
    return uv, torch.where(known, truth, torch.full_like(truth, FAR)), known


@pytest.mark.slow
@pytest.mark.parametrize("config", [INVERSE, INVERSE_SSIM, FORWARD], ids=["inverse", "inverse_ssim", "forward"])
def test_loss_is_lowest_at_the_true_depth(window: Batch, config: PhotometricConfig) -> None:
    uv, truth, known = _all_pixels(window)
    loss = PhotometricLoss(config)
    exact = loss.loss_from_depth(window, uv, truth).loss.item()
    for scale in (0.25, 0.5, 0.8, 1.25, 2.0, 4.0):
        scaled = torch.where(known, truth * scale, truth)
        off = loss.loss_from_depth(window, uv, scaled).loss.item()
        assert off > 1.5 * exact, f"x{scale}: {off:.4f} vs true depth {exact:.4f}"
    far = loss.loss_from_depth(window, uv, torch.full_like(truth, FAR)).loss.item()
    assert far > 1.5 * exact, f"constant {FAR} m: {far:.4f} vs true depth {exact:.4f}"


def _optimise_free_depth(window: Batch, config: PhotometricConfig, steps: int = 60) -> tuple[float, float]:
    """AbsRel over pixels with truth before and after Adam on a free log-depth map started at 1.5x the truth."""
    uv, truth, known = _all_pixels(window)
    loss = PhotometricLoss(config)
    log_depth = torch.where(known, truth * 1.5, truth).clamp(max=FAR).log().requires_grad_(True)
    optimiser = torch.optim.Adam([log_depth], lr=0.02)

    def abs_rel() -> float:
        return ((log_depth.detach().exp() - truth).abs() / truth)[known].mean().item()

    before = abs_rel()
    for _ in range(steps):
        optimiser.zero_grad()
        loss.loss_from_depth(window, uv, log_depth.exp()).loss.backward()
        optimiser.step()
    return before, abs_rel()


@pytest.mark.slow
def test_free_depth_moves_towards_the_truth_with_the_inverse_warp(window: Batch) -> None:
    """Textureless road and walls keep part of the error (no gradient there without smoothness)."""
    before, after = _optimise_free_depth(window, INVERSE)
    assert after < 0.9 * before, f"free depth AbsRel {before:.3f} -> {after:.3f}"


@pytest.mark.slow
def test_forward_warp_drifts_only_with_the_soft_zbuffer_gradient(window: Batch) -> None:
    """Why forward warping is off by default and its occlusion weight detached when on: with the soft
    z-buffer gradient a free depth map moves away from the truth; detached, it does not."""
    before, soft = _optimise_free_depth(window, FORWARD_SOFT)
    _, detached = _optimise_free_depth(window, FORWARD)
    assert soft > before + 0.05, f"soft z-buffer: {before:.3f} -> {soft:.3f}"
    assert detached < before + 0.01, f"detached occlusion: {before:.3f} -> {detached:.3f}"


@pytest.mark.slow
def test_composited_colours_penalise_a_spread_density_that_the_rendered_depth_hides(window: Batch) -> None:
    """``render = "colour"``: all weight at the true depth scores like the depth warp; the same expected depth
    from weights split at 0.7x and 1.3x the truth scores the same with the depth warp and worse composited."""
    uv, truth, known = _all_pixels(window)
    uv, truth = uv[:, known.all(0)], truth[:, known.all(0)]  # pixels with truth in both windows
    depth_loss, colour_loss = PhotometricLoss(INVERSE), PhotometricLoss(PhotometricConfig(render="colour"))
    samples = truth[..., None] * torch.tensor([0.7, 1.0, 1.3])  # [B, R, 3]
    sharp = torch.tensor([0.0, 1.0, 0.0]).expand_as(samples)
    spread = torch.tensor([0.5, 0.0, 0.5]).expand_as(samples)
    by_depth = depth_loss.loss_from_depth(window, uv, truth).loss.item()
    sharp_colour = colour_loss.loss_from_depth(window, uv, truth, (samples, sharp)).loss.item()
    spread_colour = colour_loss.loss_from_depth(window, uv, truth, (samples, spread)).loss.item()
    assert sharp_colour == pytest.approx(by_depth, rel=1e-4)
    assert spread_colour > 1.5 * sharp_colour, f"spread {spread_colour:.4f} vs sharp {sharp_colour:.4f}"
