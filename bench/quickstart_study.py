"""The quickstart study: does the quickstart learn the semantic BEV map, on every seed?

    python bench/quickstart_study.py --seeds 0 1 2 --out docs/results/quickstart_study.md

Runs ``letsmap recipe run recipes/quickstart.toml --set seed=K --set stages.1.labels.set_index=K`` for each seed,
as a user runs it (one process, the recipe's threads), into ``RUNS/seedK``, timing each run end to end; a seed
whose run folder already holds both evaluation tables, made with the recipe as it resolves now
(``letsmap.recipe.drift``), is read, not rerun (``--rerun`` runs it again). Then it writes one page from the runs'
``eval/*.json``: per seed the finetuned model's BEV mIoU (final evaluation) beside the per-cell majority prior and
both ceilings on the same cells, car IoU, depth after pretraining and after finetuning beside the per-row prior,
the linear FV probes of both pathways (pretrained and untrained) beside the per-pixel prior, and the issue's
targets checked per seed from those numbers.

``--variant NAME SETTING`` (repeatable) also finetunes each seed's pretrained checkpoint with one setting of
``recipes/synthetic/finetune.toml`` changed (the quickstart's finetuning stage and data: same schedule, same
trainable modules, same labelled windows), e.g. ``--variant "plain cross-entropy" 'stages.0.pretext=[{ kind =
"bev_ce" }]'`` or ``--variant "no flip" data.augment.horizontal_flip=0``, and adds a table of the variants,
the recipe's own finetuning first; ``--scratch`` adds the finetuning recipe as written, everything trained from
scratch on the same labelled windows (the untrained baseline, the synthetic study's L1 arm); ``--geometric-only``
adds the whole quickstart pretrained with the photometric loss alone (the L2 arm).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import re
import shlex
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from timing import machine

from letsmap.plugin_manager import load_plugins
from letsmap.recipe import run_differences
from letsmap.registry import Registry

ROOT = Path(__file__).resolve().parents[1]
RECIPE = Path("recipes/quickstart.toml")
FINETUNE = Path("recipes/synthetic/finetune.toml")  # the quickstart's finetuning stage alone
FINETUNED = '["semantic", "heads.bev"]'  # the quickstart's finetuning stage's trainable modules
SCRATCH = "no pretraining (L1)"
GEOMETRIC_ONLY = "geometric pathway pretrained only (L2)"
GEOMETRIC_PRETEXT = 'stages.0.pretext=[{ kind = "photometric", num_patches = 64 }]'  # the L2 sweep's pretraining
MAJORITY = "prior: per-cell majority class"
ROW_PRIOR = "prior: per-row median depth"
GEOMETRIC = "ceiling: true FV classes lifted with true depth"
LIFTING = "ceiling: this model's lifting, true classes and true density"
PIXEL_PRIOR = "prior: per-pixel majority FV class"
PROBES = {
    "semantic, pretrained": "probe: semantic pathway, this model",
    "semantic, untrained": "probe: semantic pathway, untrained",
    "geometric, pretrained": "probe: geometric pathway, this model",
    "geometric, untrained": "probe: geometric pathway, untrained",
}
CLASSES = ("road", "sidewalk", "building", "terrain", "person", "two-wheeler", "car", "truck")


def seed_overrides(seed: int) -> list[str]:
    """The quickstart for one seed: initialisation and the random 1 % label set."""
    return [f"seed={seed}", f"stages.1.labels.set_index={seed}"]


def seed_finetune_overrides(seed: int) -> list[str]:
    """The quickstart's finetuning stage alone, from scratch, on the seed's labelled windows (the L1 arm)."""
    return [f"seed={seed}", f"stages.0.labels.set_index={seed}"]


def variant_overrides(seed: int, setting: str, pretrained: Path) -> list[str]:
    """The quickstart's finetuning stage from one seed's pretraining checkpoint, with one setting changed."""
    checkpoint = pretrained / "checkpoints" / "pretrain" / "final.safetensors"
    return [*seed_finetune_overrides(seed), f"stages.0.init_from={checkpoint}", f"stages.0.trainable={FINETUNED}",
            setting]


def timed_run(recipe: Path, out: Path, overrides: list[str]) -> float:
    """``letsmap recipe run`` as a user runs it; its wall time is kept beside the run."""
    letsmap = str(Path(sys.executable).with_name("letsmap"))
    command = [letsmap, "recipe", "run", str(recipe), "--out", str(out), "--overwrite"]
    command += [part for override in overrides for part in ("--set", override)]
    (out / "study_seconds.json").unlink(missing_ok=True)  # the study's own file: --overwrite keeps foreign entries
    started = time.perf_counter()
    subprocess.run(command, cwd=ROOT, check=True)
    seconds = time.perf_counter() - started
    record = {"seconds": seconds, "threads": torch.get_num_threads()}  # the child's threads: it inherits the env
    (out / "study_seconds.json").write_text(json.dumps(record))
    return seconds


@functools.cache
def registry() -> Registry:
    return load_plugins().registry


def is_current(out: Path, recipe: Path, overrides: list[str], table: str = "finetune") -> bool:
    """A finished run, its last stage's ``table`` written, that this recipe with these overrides would run again
    now: the same resolved recipe (the files it extends included) and no checkpoint it starts from written since
    it started (``letsmap.recipe.run_differences``, as sweeps check); else it is run again."""
    done, stored = out / "study_seconds.json", out / "recipe.json"
    if not (done.is_file() and stored.is_file() and (out / "eval" / f"{table}.json").is_file()):
        return False
    return not run_differences(ROOT / recipe, overrides, stored, registry(), ROOT)


def last_model_row(table: dict[str, dict[str, float]], stage: str) -> dict[str, float]:
    """The stage's final evaluation row (``<stage> @ step N`` with the largest N)."""
    steps = {int(k.rsplit(" ", 1)[1]): v for k, v in table.items() if k.startswith(f"{stage} @ step ")}
    return steps[max(steps)]


def read_finetune(out: Path) -> dict[str, float]:
    """The final and best mIoU and car IoU of a run's finetuning stage."""
    table = json.loads((out / "eval" / "finetune.json").read_text())
    model = last_model_row(table, "finetune")
    best = max(v["miou"] for k, v in table.items() if k.startswith("finetune @ step "))
    return {"miou": model["miou"], "best": best, "car": model["iou/car"], "visible": model["bev/visible_miou"],
            "threads": json.loads((out / "study_seconds.json").read_text()).get("threads")}


def read_seed(out: Path) -> dict[str, float]:
    pretrain = json.loads((out / "eval" / "pretrain.json").read_text())
    finetune = json.loads((out / "eval" / "finetune.json").read_text())
    model, pre = last_model_row(finetune, "finetune"), last_model_row(pretrain, "pretrain")
    timing = json.loads((out / "study_seconds.json").read_text())
    row: dict[str, float] = {
        "seconds": timing["seconds"], "threads": timing.get("threads"),
        "miou": model["miou"], "visible": model["bev/visible_miou"], "car": model["iou/car"],
        "best": max(v["miou"] for k, v in finetune.items() if k.startswith("finetune @ step ")),
        "prior": finetune[MAJORITY]["miou"], "geometric": finetune[GEOMETRIC]["miou"],
        "lifting": finetune[LIFTING]["miou"],
        "depth_pre": pre["depth/abs_rel"], "delta_pre": pre["depth/delta1"],
        "depth_post": model["depth/abs_rel"], "depth_prior": pretrain[ROW_PRIOR]["depth/abs_rel"],
        "pixel_prior": pretrain[PIXEL_PRIOR]["probe/fv_miou"],
    }
    row.update({name: pretrain[label]["probe/fv_miou"] for name, label in PROBES.items()})
    row["step_s"] = pretraining_step(out / "metrics.jsonl")
    for name in CLASSES:
        row[f"model/{name}"] = model[f"iou/{name}"]
        row[f"prior/{name}"] = finetune[MAJORITY][f"iou/{name}"]
        row[f"geometric/{name}"] = finetune[GEOMETRIC][f"iou/{name}"]
        row[f"lifting/{name}"] = finetune[LIFTING][f"iou/{name}"]
    return row


def pretraining_step(metrics: Path) -> float:
    """Median seconds per pretraining step over the run's logged intervals (its samples/s)."""
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    steps = [r["samples_per_rank"] / r["samples_per_s"] for r in rows
             if r.get("stage") == "pretrain" and r.get("samples_per_s")]
    return statistics.median(steps)


def targets(r: dict[str, float]) -> dict[str, bool]:
    """The issue's per-seed targets, from the measured numbers."""
    return {
        "end to end <= 10 min": r["seconds"] <= 600,
        "mIoU >= prior + 8 pp": r["miou"] >= r["prior"] + 0.08,
        "mIoU >= 50 % of the geometric ceiling": r["miou"] >= 0.5 * r["geometric"],
        "car IoU > 5": r["car"] > 0.05,
        "lifting ceiling >= 80 % of the geometric one": r["lifting"] >= 0.8 * r["geometric"],
        "depth after finetuning within 10 % of pretraining AbsRel": r["depth_post"] <= 1.1 * r["depth_pre"],
        "semantic probe: pretrained > untrained": r["semantic, pretrained"] > r["semantic, untrained"],
    }


def threads(rows: list[dict[str, float]]) -> str:
    """The torch thread counts the runs recorded (``?`` for a run that predates the record)."""
    return " / ".join(sorted({str(r["threads"]) if r.get("threads") is not None else "?" for r in rows}))


def mean_std(values: list[float]) -> str:
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.2f} ± {std:.2f}"


def variant_table(seeds: list[int], rows: list[dict[str, float]], variants: dict[str, list[dict[str, float]]],
                  settings: dict[str, str]) -> list[str]:
    """Finetuning variants compared on the same pretrained checkpoints and labelled windows."""
    lines = ["", f"Finetuning variants, each finetuning the same pretrained checkpoints on the same labelled windows "
             f"with one setting of `{FINETUNE}` changed (seeds {seeds}; mIoU and car IoU in %, mean ± std; final "
             "evaluation, and the best of its evaluations; variant runs are not timed)"
             + (f"; {SCRATCH} finetunes no checkpoint: every module trains from scratch on the same windows"
                if SCRATCH in variants else "")
             + (f"; {GEOMETRIC_ONLY} is the whole quickstart with the photometric loss alone in pretraining (no "
                "T-MAE), then the same finetuning" if GEOMETRIC_ONLY in variants else "") + ":", "",
             "| Variant | Setting | mIoU | best | mIoU visible | Car |", "|---|---|:-:|:-:|:-:|:-:|"]
    for name, results in {"the recipe": rows, **variants}.items():
        col = lambda key, results=results: mean_std([100 * r[key] for r in results])  # noqa: E731
        setting = f"`{settings[name]}`" if name in settings else "-"
        lines.append(f"| {name} | {setting} | {col('miou')} | {col('best')} | {col('visible')} | {col('car')} |")
    return lines


def page(seeds: list[int], rows: list[dict[str, float]], command: str, commit: str,
         variants: dict[str, list[dict[str, float]]], settings: dict[str, str]) -> str:
    pct = lambda v: f"{100 * v:.2f}"  # noqa: E731
    lines = [
        "# Quickstart study: is the semantic BEV map learnt?",
        "",
        f"Generated by `{command}` on {datetime.date.today()} at commit {commit}; "
        f"{machine()} (this page's process); torch threads of the timed seed runs: {threads(rows)}"
        + (f", of the variant runs: {threads([r for rs in variants.values() for r in rs])}" if variants else "")
        + ". "
        f"Each seed K is `letsmap recipe run {RECIPE} --set seed=K --set stages.1.labels.set_index=K` "
        "(initialisation and the random 1 % label set), timed end to end (world generation included where the "
        "cache was empty). mIoU in %, on the validation towns' cells inside camera 0's frustum; the model's row "
        "is the final evaluation (best: the best of the stage's evaluations, which picks best.safetensors on "
        "the same windows). Priors and ceilings are scored on the same cells: the majority prior is fitted on "
        "the seed's labelled windows; the ceilings feed true FV classes and true depth through (a) a perfect "
        "lifter and (b) this recipe's lifting path (`letsmap.engine.ceilings`). Both lift the surfaces camera 0 "
        "sees, so a model can pass them on classes whose labelled footprint is mostly hidden behind the face "
        "the camera sees (building, truck): the labels score occluded cells, and the model learns to fill them.",
        "",
        "| Seed | Wall [min] | Pretraining step [s] | mIoU | best | mIoU visible | Car | prior: majority | "
        "ceiling: geometric | ceiling: lifting | mIoU / geometric | AbsRel pretrained | AbsRel finetuned | "
        "prior: per-row AbsRel |",
        "|---|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|:-:|",
    ]
    for seed, r in zip(seeds, rows, strict=True):
        lines.append(
            f"| {seed} | {r['seconds'] / 60:.1f} | {r['step_s']:.3f} | {pct(r['miou'])} | {pct(r['best'])} | "
            f"{pct(r['visible'])} | {pct(r['car'])} | {pct(r['prior'])} | {pct(r['geometric'])} | "
            f"{pct(r['lifting'])} | {r['miou'] / r['geometric']:.2f} | {r['depth_pre']:.3f} | {r['depth_post']:.3f} | "
            f"{r['depth_prior']:.3f} |"
        )
    col = lambda key, scale=100.0: mean_std([scale * r[key] for r in rows])  # noqa: E731
    lines.append(
        f"| mean ± std | {col('seconds', 1 / 60)} | {col('step_s', 1)} | {col('miou')} | {col('best')} | "
        f"{col('visible')} | {col('car')} | {col('prior')} | {col('geometric')} | {col('lifting')} | - | "
        f"{col('depth_pre', 1)} | {col('depth_post', 1)} | {col('depth_prior', 1)} |"
    )
    lines += [
        "",
        "Per class (IoU %, mean over the seeds):",
        "",
        "| Row | " + " | ".join(CLASSES) + " |",
        "|---|" + ":-:|" * len(CLASSES),
    ]
    for name, key in (("model (final)", "model"), (MAJORITY, "prior"), (GEOMETRIC, "geometric"), (LIFTING, "lifting")):
        cells = [f"{100 * statistics.fmean(r[f'{key}/{c}'] for r in rows):.1f}" for c in CLASSES]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Linear probe of camera 0's FV classes (8 BEV classes) on each pathway's frozen features after "
        "pretraining (`letsmap.engine.probe`: fitted on training windows, FV mIoU % on the validation windows), "
        "against the same recipe untrained (same seed) and the per-pixel majority class:",
        "",
        "| Seed | " + " | ".join(PROBES) + f" | {PIXEL_PRIOR} |",
        "|---|" + ":-:|" * (len(PROBES) + 1),
    ]
    for seed, r in zip(seeds, rows, strict=True):
        lines.append(f"| {seed} | " + " | ".join(pct(r[name]) for name in PROBES) + f" | {pct(r['pixel_prior'])} |")
    if variants:
        lines += variant_table(seeds, rows, variants, settings)
    lines += ["", "Targets (issue: the semantic BEV map must be learnt), per seed:", "",
              "| Target | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---|" + ":-:|" * len(seeds)]
    checks = [targets(r) for r in rows]
    for name in checks[0]:
        lines.append(f"| {name} | " + " | ".join("yes" if c[name] else "**no**" for c in checks) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--runs", type=Path, default=Path("runs/quickstart_study"))
    parser.add_argument("--out", type=Path, default=Path("docs/results/quickstart_study.md"))
    parser.add_argument("--rerun", action="store_true", help="run every seed again, even if its run is complete")
    parser.add_argument("--variant", nargs=2, action="append", default=[], metavar=("NAME", "SETTING"),
                        help="a finetuning variant: a name and one setting (key=value) of the finetuning recipe")
    parser.add_argument("--scratch", action="store_true",
                        help=f"also the finetuning recipe as written, from scratch ({FINETUNE}: the L1 arm)")
    parser.add_argument("--geometric-only", action="store_true",
                        help="also the quickstart pretrained with the photometric loss alone (no T-MAE: the L2 arm)")
    args = parser.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    rows = []
    for seed in args.seeds:
        out = args.runs / f"seed{seed}"
        if args.rerun or not is_current(ROOT / out, RECIPE, seed_overrides(seed)):
            print(f"seed {seed}: running", flush=True)
            timed_run(RECIPE, ROOT / out, seed_overrides(seed))
        rows.append(read_seed(ROOT / out))
        print(f"seed {seed}: mIoU {100 * rows[-1]['miou']:.2f} (prior {100 * rows[-1]['prior']:.2f}, "
              f"geometric ceiling {100 * rows[-1]['geometric']:.2f})", flush=True)
    def from_pretrained(setting: str) -> Callable[[int], list[str]]:
        return lambda seed: variant_overrides(seed, setting, args.runs / f"seed{seed}")

    planned = [(name, setting, FINETUNE, from_pretrained(setting)) for name, setting in args.variant]
    if args.scratch:
        planned.append((SCRATCH, "no init_from: everything trains from scratch", FINETUNE, seed_finetune_overrides))
    if args.geometric_only:
        planned.append((GEOMETRIC_ONLY, f"{RECIPE}, {GEOMETRIC_PRETEXT}", RECIPE,
                        lambda seed: [*seed_overrides(seed), GEOMETRIC_PRETEXT]))
    variants: dict[str, list[dict[str, float]]] = {}
    for name, _, recipe, overrides_of in planned:
        for seed in args.seeds:
            out = ROOT / args.runs / ("variant_" + re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")) / f"seed{seed}"
            overrides = overrides_of(seed)
            if args.rerun or not is_current(out, recipe, overrides):
                print(f"{name}, seed {seed}: running", flush=True)
                timed_run(recipe, out, overrides)
            variants.setdefault(name, []).append(read_finetune(out))
    settings = {name: setting for name, setting, _, _ in planned}
    command = "python bench/quickstart_study.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    text = page(args.seeds, rows, command, commit.stdout.strip() or "?", variants, settings)
    (ROOT / args.out).write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
