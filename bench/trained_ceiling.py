"""What a recipe's BEV head learns from its labelled windows when its input is perfect: the trained ceiling.

    python bench/trained_ceiling.py recipes/synthetic/finetune.toml --seeds 0 1 2 3 4 5 \
        --fraction 0.01 100 400 --design "mean collapse (the quickstart's)" "" \
        --design "conv collapse" 'model.heads.bev.collapse="conv"' --density true true \
        --density "LetsMap's pretraining" 'runs/.../seed{seed}/checkpoints/pretrain/final.safetensors' \
        --out docs/results/trained_ceiling.md

The lifting ceiling (``letsmap.engine.ceilings``) takes the majority of the true classes each cell receives:
nothing fills a hidden cell. A model trained on BEV labels does fill them, so a LetsMap at 1 % can pass that
ceiling and still be far from what the labels could teach. Here the recipe's BEV head (each ``--design``'s
overrides) is trained on the finetuning stage's labelled windows (``labels.set_index`` = the seed, the study's
label sets) with the stage's loss, optimiser, schedule and flips, but its voxels hold camera 0's true FV
classes, one-hot at the lifted feature stride (``true_class_features``), lifted by the recipe's own lifting
through its voxel grid with the true density: perfect semantics and geometry of the visible image. Its
validation mIoU (best evaluation, as the study scores) bounds what any representation learnt without labels
can give this head on this path with that many labels. A ``--density`` checkpoint's geometric pathway may
weight the true classes instead: what perfect semantics would give on that geometry. Each window's input is
computed once per orientation, lifting and density.
Writes one Markdown page with the priors and the untrained ceilings of the same cells, and beside it (``.json``)
each row's per-seed scores, which the synthetic study's page shows beside its arms.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import math
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from timing import machine
from torch import Tensor, nn

from letsmap.builtins.pretext.bev_ce import weighted_cross_entropy
from letsmap.data.augment import flip_horizontally
from letsmap.data.batch import collate
from letsmap.data.source import WindowDataset
from letsmap.engine.batches import EpochOrder, eval_batches, stage_source, stage_train_ids, stage_val_ids
from letsmap.engine.ceilings import (
    CEILINGS,
    ceiling_predictions,
    subsamples_for,
    surface_points,
    true_class_features,
    true_density,
)
from letsmap.engine.checkpoint import load_checkpoint
from letsmap.engine.metrics import BevScores
from letsmap.engine.optim import build_optimizer, lr_factor, set_lr
from letsmap.engine.priors import MAJORITY_CLASS, fit_priors
from letsmap.engine.runner import load_model_keys
from letsmap.model import build_model
from letsmap.palette import BEV_CLASSES
from letsmap.parts import FeatureMap, HeadInputs, VoxelFeatures
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import RecipeError, load_recipe

TRUTH = ("data.fv_masks=true", "data.depth=true")
TRUE_DENSITY = "true"  # a --density source: the true surface's voxels (the lifting ceiling's)


@dataclass
class Inputs:
    """Perfect head inputs of some windows, stacked: voxels ``[N, K, Y, Z, X]`` and their BEV truth."""

    voxels: VoxelFeatures
    bev: Tensor  # [N, rows, cols]
    visibility: Tensor | None  # [N, rows, cols]


_MEMO: dict[tuple, Inputs] = {}  # (ids, lifting, grid, stride, flip, density) -> inputs: seeds share windows


def perfect_inputs(source: object, ids: list[str], lifting: nn.Module, grid: object, stride: int, flip: bool,
                   density: tuple[str, Callable[[], nn.Module]] | None) -> Inputs:
    """Camera 0's true classes of windows ``ids`` (mirrored first when ``flip``) through the recipe's ``lifting``,
    weighted by the true density or, with ``density`` (a checkpoint's name and what builds its model, called only
    when the inputs are not computed yet), by the model's; four windows at a time, computed once."""
    key = (tuple(ids), repr(lifting), grid, stride, flip, None if density is None else density[0])
    if key not in _MEMO:
        model = None if density is None else density[1]()
        _MEMO[key] = _compute_inputs(source, ids, lifting, grid, stride, flip, model)
    return _MEMO[key]


def _compute_inputs(source: object, ids: list[str], lifting: nn.Module, grid: object, stride: int, flip: bool,
                    model: nn.Module | None) -> Inputs:
    parts: list[Inputs] = []
    dataset = WindowDataset(source, ids)
    for start in range(0, len(ids), 4):
        samples = [dataset[i] for i in range(start, min(start + 4, len(ids)))]
        batch = collate([flip_horizontally(s) for s in samples] if flip else samples)
        classes, depth, intrinsics = batch.fv_semantics[:, 0], batch.depth[:, 0, 0], batch.intrinsics[:, 0]
        with torch.no_grad():
            if model is None:
                points = surface_points(classes, depth, intrinsics, subsamples_for(*classes.shape[-2:]))
                density = true_density(points, grid)  # [B, 1, Y, Z, X]
            else:
                density = model(batch, wanted={"voxels"}).voxels.density
            truth = FeatureMap(true_class_features(classes, stride), stride)
            voxels = lifting(truth, intrinsics, tuple(classes.shape[-2:]), grid, density)
        parts.append(Inputs(voxels, batch.bev, batch.bev_visibility))
    return Inputs(
        VoxelFeatures(features=torch.cat([p.voxels.features for p in parts]),
                      valid=torch.cat([p.voxels.valid for p in parts]),
                      density=torch.cat([p.voxels.density for p in parts])),
        torch.cat([p.bev for p in parts]),
        None if parts[0].visibility is None else torch.cat([p.visibility for p in parts]),
    )


def pick(inputs: Inputs, flipped: Inputs, index: list[int], mirror: list[bool]) -> tuple[VoxelFeatures, Tensor]:
    """The windows ``index``, each from ``flipped`` where ``mirror`` says so."""
    rows = [(flipped if m else inputs, i) for i, m in zip(index, mirror, strict=True)]
    voxels = VoxelFeatures(features=torch.stack([src.voxels.features[i] for src, i in rows]),
                           valid=torch.stack([src.voxels.valid[i] for src, i in rows]),
                           density=torch.stack([src.voxels.density[i] for src, i in rows]))
    return voxels, torch.stack([src.bev[i] for src, i in rows])


def evaluate(head: nn.Module, val: Inputs) -> dict[str, float]:
    """The head's BEV scores on the validation windows (logits resized to the labels as the evaluation does)."""
    scores = BevScores()
    head.eval()
    with torch.no_grad():
        for start in range(0, val.bev.shape[0], 8):
            window = slice(start, start + 8)
            voxels = VoxelFeatures(val.voxels.features[window], val.voxels.valid[window], val.voxels.density[window])
            logits = head(voxels).logits
            logits = F.interpolate(logits, size=val.bev.shape[-2:], mode="bilinear", align_corners=False)
            scores.update(logits.argmax(1), val.bev[window],
                          None if val.visibility is None else val.visibility[window])
    head.train()
    return scores.summary()


def density_model(recipe: object, registry: object, checkpoint: Path) -> nn.Module:
    """The recipe's model with the checkpoint's encoder and geometric pathway, for its voxel density."""
    model = build_model(recipe.model, registry)
    load_model_keys(model, load_checkpoint(checkpoint), ["backbone", "geometric"])
    model.set_mode("finetune")
    return model.eval()


def measure(recipe_path: Path, overrides: list[str], seed: int, fraction: tuple[float, int, int],
            density_from: str | None) -> dict:
    """Train the design's head on seed ``seed``'s labelled windows at ``fraction`` (share, epochs, eval_every)
    from perfect inputs (the density of checkpoint ``density_from``, ``{seed}`` filled in, where given); its
    evaluations, the priors and the untrained ceilings on the same validation cells."""
    share, epochs, eval_every = fraction
    plugins = load_plugins()
    fixed = [f"stages.0.labels.set_index={seed}", f"stages.0.labels.fraction={share}",
             f"stages.0.epochs={epochs}", f"stages.0.eval_every={eval_every}"]
    recipe = load_recipe(recipe_path, plugins.registry, [*TRUTH, *overrides, *fixed]).recipe
    stage = recipe.stages[0]
    if stage.mode != "finetune" or stage.pretext[0].kind != "bev_ce":
        raise SystemExit(f"{recipe_path}: stages.0 must be a finetuning stage whose first loss is bev_ce")
    source = stage_source(plugins.registry.build("dataset", recipe.data), stage)
    model = build_model(recipe.model, plugins.registry)
    if any(True for _ in model.lifting.parameters()):  # it would lift the classes with untrained weights
        raise SystemExit(f"{recipe_path}: model.lifting {recipe.model.lifting.kind} learns; the trained ceiling "
                         "lifts true classes through a lifting without weights (uniform)")
    grid, stride = model.grid, model.lifted_stride
    train_ids, _ = stage_train_ids(source, stage)
    val_ids = stage_val_ids(source, stage)
    started = time.perf_counter()
    density = None
    if density_from is not None:
        checkpoint = Path(density_from.format(seed=seed))
        density = (str(checkpoint), functools.cache(lambda: density_model(recipe, plugins.registry, checkpoint)))
    inputs = perfect_inputs(source, train_ids, model.lifting, grid, stride, False, density)
    augment = getattr(recipe.data, "augment", None)  # a dataset config without one never flips
    flip = augment.horizontal_flip if augment is not None else 0.0
    flipped = perfect_inputs(source, train_ids, model.lifting, grid, stride, True, density) if flip > 0 else inputs
    val = perfect_inputs(source, val_ids, model.lifting, grid, stride, False, density)
    prepared = time.perf_counter() - started

    torch.manual_seed(recipe.seed * 1000 + seed)
    head_config = recipe.model.heads["bev"]
    head = plugins.registry.build("head", head_config)(
        HeadInputs(channels=len(BEV_CLASSES), stride=stride, grid=grid, density=True))
    loss_config = stage.pretext[0]
    weights = loss_config.weights()
    weights = None if weights is None else torch.tensor(weights)
    optimizer = build_optimizer(head.parameters(), stage.optimizer)
    order = EpochOrder(len(train_ids), stage.batch_size, 1, 0, recipe.seed, stage.accumulate)
    total = stage.steps or math.ceil(stage.epochs * order.steps_per_epoch)
    evaluations: dict[int, dict[str, float]] = {}
    step, epoch = 0, 0
    while step < total:
        coins = torch.Generator().manual_seed(recipe.seed * 100_003 + epoch)
        for index in order.rank_batches(epoch):
            if step >= total:
                break
            mirror = (torch.rand(len(index), generator=coins) < flip).tolist()
            voxels, target = pick(inputs, flipped, index, mirror)
            set_lr(optimizer, stage.optimizer.lr, lr_factor(step, stage.schedule, order.steps_per_epoch, total))
            logits = F.interpolate(head(voxels).logits, size=target.shape[-2:], mode="bilinear",
                                   align_corners=False)
            loss = weighted_cross_entropy(logits, target.long(), weights, loss_config.ohem, "bev_ce")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            if step % stage.eval_every == 0 or step == total:
                evaluations[step] = evaluate(head, val)
        epoch += 1

    references = untrained_references(source, val_ids, grid, stride)
    prior = fit_priors(source, stage, depth=False, bev=True, depth_range=None).bev
    prior_scores = BevScores()
    prior_scores.update(prior.predictions(val.bev)[MAJORITY_CLASS], val.bev, val.visibility)
    references[MAJORITY_CLASS] = prior_scores.summary()
    best = max(evaluations.values(), key=lambda row: row["miou"])
    return {"best": best, "final": evaluations[total], "evaluations": evaluations, "labelled": len(train_ids),
            "validation": len(val_ids), "steps": total, "prepared_s": prepared,
            "seconds": time.perf_counter() - started,
            "references": references}


_REFERENCES: dict[tuple, dict[str, dict[str, float]]] = {}


def untrained_references(source: object, ids: list[str], grid: object, stride: int) -> dict[str, dict[str, float]]:
    """Both untrained ceilings' scores on windows ``ids`` (``ceiling_predictions``), computed once per grid."""
    key = (tuple(ids), grid, stride)
    if key not in _REFERENCES:
        scores = {name: BevScores() for name in CEILINGS}
        for batch in eval_batches(source, ids, 4, 1, 0, 0):
            guesses = ceiling_predictions(batch.fv_semantics[:, 0], batch.depth[:, 0, 0], batch.intrinsics[:, 0],
                                          grid, stride, tuple(batch.bev.shape[-2:]))
            for name, guess in guesses.items():
                scores[name].update(guess, batch.bev, batch.bev_visibility)
        _REFERENCES[key] = {name: row.summary() for name, row in scores.items()}
    return dict(_REFERENCES[key])


def mean_std(values: list[float]) -> str:
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{100 * statistics.fmean(values):.2f} ± {100 * spread:.2f}"


def page(recipe: Path, rows: list[tuple[str, str, float]], overrides: dict[str, list[str]],
         densities: dict[str, str], results: dict[tuple[str, str, float], list[dict]], seeds: list[int],
         command: str) -> str:
    """The page: one row per design, density and label fraction, then the untrained references."""
    classes = [f"iou/{name}" for name in BEV_CLASSES]
    header = " | ".join(c.removeprefix("iou/") for c in classes)
    lines = [
        "# Trained ceiling: the BEV head trained from perfect inputs (generated by bench/trained_ceiling.py)",
        "",
        f"`{command}` wrote this page on {datetime.date.today()} ({machine()}). Recipe `{recipe}`; seeds {seeds} "
        "(seed k trains on label set k, the study's). mIoU in %, mean ± std over seeds, best validation "
        "evaluation (the study's reading), every scored cell; *visible* = the cells camera 0 sees.",
        "",
        "Each row trains the recipe's BEV head (the design's overrides) with the stage's loss, optimiser, "
        "schedule, epochs and flips on the labelled windows, its voxels holding camera 0's true FV classes "
        "(one-hot at the lifted feature stride), weighted by the density the row names: the true one (the "
        "lifting ceiling's) or a pretraining checkpoint's geometric pathway. With the true density it bounds what "
        "a representation learnt without labels can give this head on this path from that many labels; with a "
        "checkpoint's, what perfect semantics would give on that geometry. A model's own scores are in the "
        "study's pages (synthetic_study.md, synthetic_tmae_study.md).",
        "",
        f"| design | density | labels | labelled windows | mIoU | final mIoU | mIoU visible | {header} | minutes |",
        "|---|:-:|:-:|:-:|:-:|:-:|:-:|" + ":-:|" * len(classes) + ":-:|",
    ]
    for name, density, share in rows:
        runs = results[(name, density, share)]
        best = [r["best"] for r in runs]
        lines.append(
            f"| {name} | {density} | {100 * share:g} % | {runs[0]['labelled']} | "
            f"{mean_std([b['miou'] for b in best])} | {mean_std([r['final']['miou'] for r in runs])} | "
            f"{mean_std([b['bev/visible_miou'] for b in best])} | "
            + " | ".join(mean_std([b[c] for b in best]) for c in classes)
            + f" | {statistics.fmean(r['seconds'] for r in runs) / 60:.1f} |")
    lines += ["", "On the same validation cells, untrained (the prior from each seed's labelled windows):", "",
              f"| reference | labels | mIoU | mIoU visible | {header} |", "|---|:-:|:-:|:-:|" + ":-:|" * len(classes)]
    for share in dict.fromkeys(share for _, _, share in rows):
        runs = next(results[key] for key in results if key[2] == share)
        for ref in (MAJORITY_CLASS, *CEILINGS):
            refs = [r["references"][ref] for r in runs]
            lines.append(f"| {ref} | {100 * share:g} % | {mean_std([r['miou'] for r in refs])} | "
                         f"{mean_std([r['bev/visible_miou'] for r in refs])} | "
                         + " | ".join(mean_std([r[c] for r in refs]) for c in classes) + " |")
    lines += ["", "The designs' overrides (`--set`), the densities' sources, and per row each seed's best mIoU:", ""]
    lines += [f"- design {name}: `{' '.join(sets) or '(recipe as written)'}`" for name, sets in overrides.items()]
    lines += [f"- density {name}: `{source}`" for name, source in densities.items()]
    for name, density, share in rows:
        runs = results[(name, density, share)]
        per_seed = ", ".join(f"seed {k} {100 * r['best']['miou']:.2f}" for k, r in zip(seeds, runs, strict=True))
        lines.append(f"- {name}, {density} density, {100 * share:g} %: {per_seed}; {runs[0]['steps']} steps")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", type=Path)
    parser.add_argument("--design", nargs=2, action="append", metavar=("NAME", "OVERRIDES"), required=True)
    parser.add_argument("--density", nargs=2, action="append", metavar=("NAME", "SOURCE"),
                        help=f"'{TRUE_DENSITY}' or a pretraining checkpoint ({{seed}} filled in) whose geometric "
                        "pathway's density weights the true classes; default: the true density alone")
    parser.add_argument("--fraction", nargs=3, action="append", metavar=("SHARE", "EPOCHS", "EVAL_EVERY"),
                        required=True, help="a label fraction, its epochs and evaluation interval (steps)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    overrides = {name: shlex.split(sets) for name, sets in args.design}
    registry = load_plugins().registry
    for name, sets in overrides.items():  # a design the recipe refuses is refused before any training
        try:
            load_recipe(args.recipe, registry, [*TRUTH, *sets])
        except RecipeError as error:
            parser.error(f"--design {name!r}: {error}")
    densities = dict(args.density or [("true", TRUE_DENSITY)])
    fractions = [(float(share), int(epochs), int(every)) for share, epochs, every in args.fraction]
    rows = [(name, density, f[0]) for f in fractions for density in densities for name in overrides]
    results: dict[tuple[str, str, float], list[dict]] = {}
    for fraction in fractions:
        for density, source in densities.items():
            for name, sets in overrides.items():
                for seed in args.seeds:
                    r = measure(args.recipe, sets, seed, fraction, None if source == TRUE_DENSITY else source)
                    results.setdefault((name, density, fraction[0]), []).append(r)
                    print(f"{name}, {density} density, {100 * fraction[0]:g} %, seed {seed}: best "
                          f"{100 * r['best']['miou']:.2f}, final {100 * r['final']['miou']:.2f}; prior "
                          f"{100 * r['references'][MAJORITY_CLASS]['miou']:.2f} ({r['seconds']:.0f} s, inputs "
                          f"{r['prepared_s']:.0f} s)", flush=True)
    command = "python bench/trained_ceiling.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(page(args.recipe, rows, overrides, densities, results, args.seeds, command),
                        encoding="utf-8")
    records = [{"design": name, "density": density, "fraction": share, "seeds": args.seeds,
                "best": [r["best"] for r in results[(name, density, share)]]} for name, density, share in rows]
    args.out.with_suffix(".json").write_text(json.dumps({"command": command, "rows": records}, indent=1) + "\n",
                                             encoding="utf-8")


if __name__ == "__main__":
    main()
