"""Cost of the LetsMap model at the paper's configuration on this machine.

Run: ``python bench/bench_model.py [--height 448 --width 1344 --variant vitb14 --window 4 --threads N]``.
Builds the model from a recipe-like ``model`` section (DINOv2 ViT-B/14 frozen, BiFPN + density
field, masked-conv semantic adapter, uniform lifting, SkyEye's 96 x 34 x 88 voxel grid of 0.595 m,
RGB + BEV heads) with random weights, on a random window of 2 cameras x ``window`` timesteps, and
prints:

- one pretraining step (photometric + T-MAE forward and backward, batch 1): seconds and the
  process's peak resident memory above what it held before (targets: < 16 GB);
- one BEV inference (``predict_bev`` under no_grad) against the backbone's forward alone: the
  ratio (target: <= 1.3); the pretraining step against it too (target: <= 3.5);
- one finetuning epoch (BEV cross-entropy, batch 1, ``frames`` labelled frames) with the frozen
  encoder's maps read from the feature cache (filled by a first epoch) against one without it
  (target: <= 0.25).

Times are CPU seconds of this process (``time.process_time``; run with one thread). Peak memory is
``resource.getrusage`` max RSS, which only grows: inference runs first, so its peak is measured
before the larger pretraining step.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import torch

from letsmap.data.batch import Batch
from letsmap.engine.feature_cache import FeatureCache
from letsmap.geometry.camera import intrinsics_matrix
from letsmap.geometry.se3 import make_pose
from letsmap.model import LetsMapModel, build_model, build_pretexts
from letsmap.parts import run_pretexts
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import recipe_model
from letsmap.registry import Registry


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux reports KiB


def paper_model(registry: Registry, variant: str) -> LetsMapModel:
    section = (
        recipe_model(registry)
        .model_fields["model"]
        .annotation.model_validate(
            {
                "backbone": {"kind": "dinov2", "variant": variant, "frozen": True},
                "geometric": {"adapter": {"kind": "bifpn"}, "field": {"kind": "density"}},
                "semantic": {"adapter": {"kind": "masked_conv"}},
                "lifting": {"kind": "uniform"},
                "heads": {"rgb": {"kind": "rgb"}, "bev": {"kind": "bev"}},
            }  # voxel_grid: the recipe default, SkyEye's KITTI-360 grid
        )
    )
    return build_model(section, registry)


def random_window(height: int, width: int, steps: int, cameras: int = 2, bev: tuple[int, int] | None = None) -> Batch:
    """Random images, a KITTI-360-like pinhole (f ~ 0.41 W) and a rig driving 1 m per timestep; with ``bev``
    (rows, cols), random labels of the 8 classes."""
    k = intrinsics_matrix(0.41 * width, 0.41 * width, (width - 1) / 2, (height - 1) / 2)
    eye = torch.eye(3, dtype=torch.float64)
    offsets = [make_pose(eye, torch.tensor([0.6 * c, 0.0, 0.0], dtype=torch.float64)) for c in range(cameras)]
    poses = [make_pose(eye, torch.tensor([0.0, 0.0, float(t)], dtype=torch.float64)) for t in range(steps)]
    return Batch(
        images=torch.rand(1, steps, cameras, 3, height, width),
        intrinsics=k.expand(1, cameras, 3, 3).clone(),
        cam_to_ego=torch.stack(offsets)[None].float(),
        ego_poses=torch.stack(poses)[None, :, None].expand(-1, -1, cameras, -1, -1).clone(),  # [1, T, C, 4, 4]
        sample_ids=["bench;0000000000"],
        bev=torch.randint(0, 8, (1, *bev)) if bev is not None else None,
    )


def timed(fn: object) -> tuple[float, object]:
    """CPU seconds of this process running ``fn`` (with one torch thread, its compute: on shared cores the wall
    clock also counts the other jobs, and swung a ratio of two back-to-back timings by 30 %)."""
    start = time.process_time()
    result = fn()  # type: ignore[operator]
    return time.process_time() - start, result


def finetuning_epochs(model: LetsMapModel, registry: Registry, frames: list[Batch], folder: Path) -> dict[str, float]:
    """Seconds of one finetuning epoch over ``frames`` with the encoder's maps read from a feature cache
    (filled by a first, untimed epoch) and of one without it."""
    model.set_mode("finetune")
    model.train()
    pretexts = build_pretexts([registry.spec("pretext", "bev_ce").config()], registry)
    optimiser = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=1e-3)

    def epoch() -> None:
        for batch in frames:
            optimiser.zero_grad()
            run_pretexts(model, pretexts, batch)[0].loss.backward()
            optimiser.step()

    with model.backbone.cached(FeatureCache.for_encoder(folder, {"bench": "paper"}, model.backbone.encoder, "fp32")):
        epoch()
        cached_s, _ = timed(epoch)
    uncached_s, _ = timed(epoch)
    return {"finetune_epoch_cached_s": cached_s, "finetune_epoch_s": uncached_s,
            "cached_over_uncached": cached_s / uncached_s}  # fmt: skip


def measure_paper(
    height: int, width: int, variant: str, window: int, repeats: int, frames: int = 2
) -> dict[str, float]:
    """Time and peak memory of BEV inference vs the backbone alone, of one pretraining step, and the time of a
    finetuning epoch over ``frames`` labelled frames with and without the feature cache."""
    torch.manual_seed(0)
    registry = load_plugins(autoload=False).registry
    model = paper_model(registry, variant)
    batch = random_window(height, width, window)
    model.eval()
    reference = batch.images[:, 0, 0]
    base = peak_rss_gib()
    with torch.no_grad():
        model.backbone(reference)  # warm-up
        model.predict_bev(batch)
        backbone_s = min(timed(lambda: model.backbone(reference))[0] for _ in range(repeats))
        bev_s = min(timed(lambda: model.predict_bev(batch))[0] for _ in range(repeats))
    inference_peak = peak_rss_gib() - base

    model.train()
    kinds = ("photometric", "tmae")
    pretexts = build_pretexts([registry.spec("pretext", kind).config() for kind in kinds], registry)

    def step() -> None:
        sum(out.loss for out in run_pretexts(model, pretexts, batch)).backward()

    step_s, _ = timed(step)
    pretrain_peak = peak_rss_gib() - base
    grid = model.grid
    labelled = [random_window(height, width, 1, cameras=1, bev=(grid.nz, grid.nx)) for _ in range(frames)]
    with tempfile.TemporaryDirectory() as folder:
        finetuning = finetuning_epochs(model, registry, labelled, Path(folder))
    return {
        "voxels": grid.nx * grid.ny * grid.nz,
        "backbone_s": backbone_s,
        "bev_inference_s": bev_s,
        "bev_over_backbone": bev_s / backbone_s,
        "inference_peak_gib": inference_peak,
        "pretrain_step_s": step_s,
        "step_over_backbone": step_s / backbone_s,
        "pretrain_peak_gib": pretrain_peak,
        "process_peak_gib": peak_rss_gib(),
        "finetune_frames": frames,
        **finetuning,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--height", type=int, default=448)
    parser.add_argument("--width", type=int, default=1344)
    parser.add_argument("--variant", default="vitb14")
    parser.add_argument("--window", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2, help="timed repetitions of the inference comparison")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    args = parser.parse_args()
    if args.threads is not None:  # on a shared machine, spinning thread pools distort the small ops the most
        torch.set_num_threads(args.threads)
    print(
        f"image {args.height}x{args.width}, dinov2 {args.variant}, window {args.window} x 2 cameras, "
        f"threads {torch.get_num_threads()}"
    )
    r = measure_paper(args.height, args.width, args.variant, args.window, args.repeats)
    print(f"voxels                  {r['voxels']:8d}")
    print(f"backbone forward        {r['backbone_s']:8.2f} s")
    print(f"BEV inference           {r['bev_inference_s']:8.2f} s   ratio {r['bev_over_backbone']:.2f} (target <= 1.3)")
    print(f"inference peak RSS      {r['inference_peak_gib']:8.2f} GiB above start")
    print(f"pretraining step        {r['pretrain_step_s']:8.2f} s   ratio {r['step_over_backbone']:.2f} "
          "(target <= 3.5)")  # fmt: skip
    print(
        f"pretraining peak RSS    {r['pretrain_peak_gib']:8.2f} GiB above start "
        f"({r['process_peak_gib']:.2f} GiB total) (target < 16)"
    )
    print(
        f"finetuning epoch        {r['finetune_epoch_s']:8.2f} s, {r['finetune_epoch_cached_s']:.2f} s with the "
        f"feature cache ({r['finetune_frames']} frames)   ratio {r['cached_over_uncached']:.2f} (target <= 0.25)"
    )


if __name__ == "__main__":
    main()
