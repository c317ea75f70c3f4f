"""Where a pretrained geometric pathway puts the lifting's weight: the voxel density against the true surface.

    python bench/density_profile.py recipes/synthetic/finetune.toml --seeds 0 1 2 \
        --density "LetsMap's pretraining" 'runs/.../seed{seed}/checkpoints/pretrain/final.safetensors' \
        --out docs/results/density_profile.md

The trained ceiling (bench/trained_ceiling.py) says how much of the BEV map a checkpoint's density loses
against the true one; this says where. On camera 0's validation windows every valid voxel gets the
occupancy the lifting's ``occupancy`` weight uses, 1 - exp(-sigma * voxel size), and is placed by its
camera-frame z minus the true depth of the pixel its centre projects to (the pixel the lifting copies its
feature from): in front of the surface that pixel shows, on it, or behind it (hidden: under the ground,
inside or behind an object). A voxel is on the surface when it holds some of camera 0's true surface
(``true_density``, the lifting ceiling's). A perfect field puts its weight on the surface voxels; the
untrained field (the recipe's initialisation) is the reference that learnt nothing.
"""

from __future__ import annotations

import argparse
import datetime
import shlex
import statistics
import sys
from pathlib import Path

import torch
from timing import machine
from torch import Tensor, nn
from trained_ceiling import TRUTH, density_model

from letsmap.data.source import DatasetSource
from letsmap.engine.batches import eval_batches, stage_source, stage_val_ids
from letsmap.engine.ceilings import subsamples_for, surface_points, true_class_features, true_density
from letsmap.geometry.voxels import VoxelGridSpec, lift_feature_image, voxel_occupancy
from letsmap.model import build_model
from letsmap.palette import BEV_CLASSES
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe

UNTRAINED = "untrained"  # a --density source: the recipe's field as initialised (seeded by the seed)
EDGES = (-8.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0, 8.0, 16.0)  # m, voxel z minus the pixel's true depth
SUMMARY = ("in front", "on the surface", "behind", "weight on the surface")


class Profile:
    """Sums of occupancy and voxel counts per bucket over windows."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, bucket: str, occupancy: Tensor) -> None:
        self.sums[bucket] = self.sums.get(bucket, 0.0) + occupancy.sum().item()
        self.counts[bucket] = self.counts.get(bucket, 0) + occupancy.numel()

    def mean(self, bucket: str) -> float:
        return self.sums.get(bucket, 0.0) / max(self.counts.get(bucket, 0), 1)

    def values(self) -> dict[str, float]:
        """Each bucket's mean occupancy, and the share of all occupancy on surface voxels."""
        means = {bucket: self.mean(bucket) for bucket in self.sums}
        means["weight on the surface"] = self.sums.get("on the surface", 0.0) / max(self.sums.get("valid", 0.0), 1e-9)
        return means


def bins() -> list[str]:
    return [f"{lo:+g} to {hi:+g} m" for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True)]


def add_windows(result: Profile, classes: Tensor, depth: Tensor, intrinsics: Tensor, sigma: Tensor | None,
                grid: VoxelGridSpec) -> None:
    """Adds the occupancy of density ``sigma`` [B, 1, Y, Z, X] (None: the true surface's) to ``result``, placed
    against camera 0's true classes [B, H, W], depth [B, H, W] (m) and intrinsics [B, 3, 3]."""
    surface = true_density(surface_points(classes, depth, intrinsics, subsamples_for(*classes.shape[-2:])),
                           grid)  # [B, 1, Y, Z, X]
    maps = torch.cat([depth[:, None].float(), true_class_features(classes, 1)], dim=1)  # [B, 1 + K, H, W]
    lifted, valid, _ = lift_feature_image(maps, None, intrinsics.float(), tuple(classes.shape[-2:]), grid)
    occupancy = voxel_occupancy((surface if sigma is None else sigma).float(), grid)
    z = grid.centres(dtype=torch.float32)[..., 2][None, None]  # [1, 1, Y, Z, X]
    offset = z - lifted[:, :1]  # voxel z minus the true depth at its projection
    pixel_class = lifted[:, 1:].argmax(dim=1, keepdim=True)
    valid = valid.bool()
    on = valid & (surface > 0)
    off = valid & (surface == 0)
    result.add("valid", occupancy[valid])
    result.add("on the surface", occupancy[on])
    result.add("in front", occupancy[off & (offset < 0)])
    result.add("behind", occupancy[off & (offset >= 0)])
    for k, name in enumerate(BEV_CLASSES):
        result.add(f"surface: {name}", occupancy[on & (pixel_class == k)])
    for name, lo, hi in zip(bins(), EDGES[:-1], EDGES[1:], strict=True):
        result.add(name, occupancy[valid & (offset >= lo) & (offset < hi)])


def profile(grid: VoxelGridSpec, source: DatasetSource, ids: list[str], model: nn.Module | None) -> dict[str, float]:
    """The occupancy profile of ``model``'s density (None: the true surface's) in ``grid`` over windows ``ids``."""
    result = Profile()
    for batch in eval_batches(source, ids, 4, 1, 0, 0):
        with torch.no_grad():
            sigma = None if model is None else model(batch, wanted={"voxels"}).voxels.density
            add_windows(result, batch.fv_semantics[:, 0], batch.depth[:, 0, 0], batch.intrinsics[:, 0], sigma, grid)
    return result.values()


def cell(values: list[float], share: bool = False) -> str:
    scale = 100 if share else 1
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{scale * statistics.fmean(values):.{1 if share else 3}f} ± {scale * spread:.{1 if share else 3}f}"


def page(rows: dict[str, list[dict[str, float]]], sources: dict[str, str], seeds: list[int], recipe: Path,
         windows: int, command: str) -> str:
    lines = [
        "# Density profile: where the geometric pathway puts the lifting's weight (generated by "
        "bench/density_profile.py)", "",
        f"`{command}` wrote this page on {datetime.date.today()} ({machine()}). Recipe `{recipe}`; {windows} "
        f"validation windows; seeds {seeds} (each seed's checkpoint, n the seeds it exists for; the true surface does "
        "not vary).", "",
        "Each voxel's occupancy 1 - exp(-sigma * voxel size), mean ± std over seeds, by where the voxel lies: on a "
        "voxel holding camera 0's true surface, or off it in front of / behind the surface shown by the pixel "
        "its centre projects to (the pixel whose feature the lifting copies). *Weight on the surface*: the share "
        "of all the occupancy over valid voxels that lies on surface voxels (%). The true surface's row is what "
        "the lifting ceiling and the trained ceiling's true density use; the untrained field learnt nothing.", "",
        f"| density | {' | '.join(SUMMARY)} |", f"|---|{':-:|' * len(SUMMARY)}",
    ]
    for name, values in rows.items():
        cells = [cell([v[b] for v in values], share=b == "weight on the surface") for b in SUMMARY]
        lines.append(f"| {name} (n={len(values)}) | {' | '.join(cells)} |")
    classes = [f"surface: {name}" for name in BEV_CLASSES]
    lines += ["", "Mean occupancy of the surface voxels by the class of the pixel their centre projects to:", "",
              f"| density | {' | '.join(c.removeprefix('surface: ') for c in classes)} |",
              f"|---|{':-:|' * len(classes)}"]
    for name, values in rows.items():
        lines.append(f"| {name} | {' | '.join(cell([v.get(c, 0.0) for v in values]) for c in classes)} |")
    lines += ["", "Mean occupancy of every valid voxel by its z minus the true depth of its pixel (negative: in "
              "front of the surface):", "", f"| density | {' | '.join(bins())} |", f"|---|{':-:|' * len(bins())}"]
    for name, values in rows.items():
        lines.append(f"| {name} | {' | '.join(cell([v[b] for v in values]) for b in bins())} |")
    lines += ["", "Sources:", ""] + [f"- {name}: `{source}`" for name, source in sources.items()]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", type=Path)
    parser.add_argument("--density", nargs=2, action="append", metavar=("NAME", "CHECKPOINT"), default=[],
                        help=f"a pretraining checkpoint ({{seed}} filled in) or '{UNTRAINED}'")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    plugins = load_plugins()
    recipe = load_recipe(args.recipe, plugins.registry, list(TRUTH)).recipe
    stage = recipe.stages[0]
    source = stage_source(plugins.registry.build("dataset", recipe.data), stage)
    ids = stage_val_ids(source, stage)
    sources = {"true surface": "the world's depth and classes (true_density)", **dict(args.density)}
    rows: dict[str, list[dict[str, float]]] = {}
    grid = build_model(recipe.model, plugins.registry).grid
    rows["true surface"] = [profile(grid, source, ids, None)]
    for name, checkpoint in args.density:
        for seed in args.seeds:
            if checkpoint == UNTRAINED:
                torch.manual_seed(seed)
                model = build_model(recipe.model, plugins.registry).eval()
            elif Path(checkpoint.format(seed=seed)).is_file():
                model = density_model(recipe, plugins.registry, Path(checkpoint.format(seed=seed)))
            else:
                print(f"{name}, seed {seed}: no {checkpoint.format(seed=seed)}, skipped", flush=True)
                continue
            rows.setdefault(name, []).append(profile(grid, source, ids, model))
            print(f"{name}, seed {seed}: weight on the surface {100 * rows[name][-1]['weight on the surface']:.1f} %",
                  flush=True)
    command = "python bench/density_profile.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page(rows, sources, args.seeds, args.recipe, len(ids), command), encoding="utf-8")


if __name__ == "__main__":
    main()
