"""The label selection study: which 1 % to label? Each label strategy against random splits, from one L3 checkpoint.

    python bench/label_selection_study.py --checkpoint CK   # CK: an L3 pretraining checkpoint of the quickstart's
                                                            # model, e.g. seed 0's of the 0 arm of
                                                            # recipes/synthetic/pretrain_l3_own_mask_ratio.sweep.toml
    python bench/label_selection_study.py --smoke           # the tiny recipe, 1 seed, 1 step: that the script works

For every strategy, label fraction and seed K it writes a split with ``letsmap labels select RECIPE --budget P%
--strategy S --seed K --checkpoint CK`` (the finetuning stage's training windows, no label read), finetunes the
checkpoint on it with ``letsmap recipe run RECIPE --set seed=K --set stages.finetune.labels={ mode = "file", ... }``
(the synthetic study's finetuning stage, ``recipes/synthetic/finetune.toml``: the quickstart's, with its trainable
modules and the sweeps' epochs per fraction) and reads the run's ``eval/finetune.json``: the final mIoU beside the
per-cell majority prior (fitted on that split's labelled windows) and both ceilings (the same validation cells).
A run whose folder is complete for the recipe as it resolves now, its checkpoint not written since it started, is
read, not rerun (``--rerun`` reruns).
One page is written: mIoU mean ± std per strategy and fraction, the priors and ceilings beside, and per fraction
whether a strategy beats random by more than random's standard deviation and narrows the spread.
"""

from __future__ import annotations

import argparse
import datetime
import json
import shlex
import statistics
import subprocess
import sys
from pathlib import Path

from quickstart_study import (
    FINETUNED,
    GEOMETRIC,
    LIFTING,
    MAJORITY,
    ROOT,
    is_current,
    last_model_row,
    mean_std,
    timed_run,
)
from timing import machine

RECIPE = Path("recipes/synthetic/finetune.toml")
SMOKE_RECIPE = Path("tests/engine/tiny_real.toml")
EPOCHS = {1.0: 100, 5.0: 80, 10.0: 50, 100.0: 20}  # per label %: the label sweeps' link (labels_l3_own_ratio0)
STRATEGIES = ("random", "spread", "k_center")
LETSMAP = str(Path(sys.executable).with_name("letsmap"))


def split_arguments(recipe: Path, checkpoint: Path, strategy: str, budget: str, seed: int | str, out: Path,
                    world: list[str]) -> list[str]:  # fmt: skip
    """The arguments of ``letsmap labels select`` for one cell of the study (``budget``: '1%')."""
    arguments = ["labels", "select", str(recipe), "--budget", budget, "--strategy", strategy, "--seed", str(seed),
                 "--checkpoint", str(checkpoint), "--out", str(out), "--overwrite"]  # fmt: skip
    return arguments + [part for override in world for part in ("--set", override)]


def run_overrides(checkpoint: Path, split: Path, seed: int | str, epochs: int | str | None,
                  eval_every: int | None = None) -> list[str]:  # fmt: skip
    """The finetuning stage from ``checkpoint`` on the split, seeded by K (initialisation and batch order), with
    the quickstart's trainable modules; ``epochs`` None keeps the recipe's length (the smoke run's one step), whose
    one-window splits then take batches of one; ``eval_every`` None keeps the recipe's evaluation interval."""
    overrides = [f"seed={seed}", f"stages.finetune.labels={{ mode = \"file\", path = {json.dumps(str(split))} }}",
                 f"stages.finetune.init_from={checkpoint}", f"stages.finetune.trainable={FINETUNED}"]  # fmt: skip
    overrides += ["stages.finetune.batch_size=1"] if epochs is None else [f"stages.finetune.epochs={epochs}"]
    return overrides + ([f"stages.finetune.eval_every={eval_every}"] if eval_every is not None else [])


def read_run(out: Path) -> dict[str, float]:
    """Final mIoU, best mIoU and the prior and ceiling rows of a run's finetuning evaluation."""
    table = json.loads((out / "eval" / "finetune.json").read_text())
    best = max(v["miou"] for k, v in table.items() if k.startswith("finetune @ step "))
    row = {"miou": last_model_row(table, "finetune")["miou"], "best": best, "prior": table[MAJORITY]["miou"]}
    row.update({name: table[label]["miou"] for name, label in (("geometric", GEOMETRIC), ("lifting", LIFTING))
                if label in table})  # fmt: skip  (absent where the data has no FV classes or depth)
    return row


def weights_digest(checkpoint: Path) -> str:
    """The checkpoint's model weights' digest: which pretraining the page's cells start from, whatever its path."""
    from letsmap.engine.checkpoint import load_checkpoint, tensor_digest

    return tensor_digest(load_checkpoint(ROOT / checkpoint).model)[:16]


def smoke_checkpoint(runs: Path, world: list[str]) -> Path:
    """A pretraining checkpoint of the tiny recipe (one step), for the smoke run."""
    out = runs / "pretrain"
    timed_run(SMOKE_RECIPE, ROOT / out, world)
    return out / "checkpoints" / "pretrain" / "final.safetensors"


def verdicts(results: dict[tuple[str, float], list[dict[str, float]]], fractions: list[float]) -> list[str]:
    """Per fraction and strategy: the mIoU gain over random against random's standard deviation, and the spread."""
    lines = []
    for percentage in fractions:
        base = [100 * r["miou"] for r in results.get(("random", percentage), [])]
        if len(base) < 2:
            continue
        base_std = statistics.stdev(base)
        for (strategy, p), rows in results.items():
            values = [100 * r["miou"] for r in rows]
            if p != percentage or strategy == "random" or len(values) < 2:
                continue
            gain, std = statistics.fmean(values) - statistics.fmean(base), statistics.stdev(values)
            lines.append(
                f"- {percentage:g} %, {strategy}: {gain:+.2f} pp over random, random's std {base_std:.2f}: "
                f"{'more' if gain > base_std else 'not more'} than one std; its own std {std:.2f} "
                f"({'narrower' if std < base_std else 'not narrower'} than random's)."
            )
    return lines


def page(results: dict[tuple[str, float], list[dict[str, float]]], seeds: list[int], fractions: list[float],
         recipe: Path, checkpoint: Path, command: str, smoke: bool, eval_every: int | None) -> str:  # fmt: skip
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    epochs = None if smoke else "E"
    col = lambda rows, key: mean_std([100 * r[key] for r in rows]) if all(key in r for r in rows) else "-"  # noqa: E731
    lines = [
        "# Label selection study: which 1 % to label?" + (" (smoke run: not a result)" if smoke else ""),
        "",
        f"Generated by `{command}` on {datetime.date.today()} at commit {commit.stdout.strip() or '?'}; {machine()}. "
        f"Every cell finetunes the same pretrained checkpoint `{checkpoint}` (weights digest "
        f"`{weights_digest(checkpoint)}`, `letsmap.engine.checkpoint.tensor_digest`) with the finetuning stage of "
        f"`{recipe}` on a split the strategy chose from the training windows, seeds {seeds} (seed K: the "
        "strategy's seed and the run's). mIoU in %, mean ± std over the seeds, on the validation towns' cells "
        "inside camera 0's frustum; the model's number is the final evaluation (best: the best of the stage's "
        "evaluations). The majority prior is fitted on each split's labelled windows; the ceilings are scored on "
        "the same cells (`letsmap.engine.ceilings`).",
        "",
        "Commands of one cell (strategy S, label % P, seed K; E epochs: "
        + ", ".join(f"{count} at {p:g} %" for p, count in EPOCHS.items() if p in fractions) + "):",
        "",
        "```bash",
        shlex.join(["letsmap", *split_arguments(recipe, checkpoint, "S", "P%", "K", Path("SPLIT.json"), [])]),
        f"letsmap recipe run {recipe} --out RUN "
        + " ".join(f"--set {shlex.quote(o)}"
                   for o in run_overrides(checkpoint, Path("SPLIT.json"), "K", epochs, eval_every)),
        "```",
        "",
        "| Strategy | Labels | mIoU | best | prior: majority | ceiling: geometric | ceiling: lifting |",
        "|---|:-:|:-:|:-:|:-:|:-:|:-:|",
    ]
    for (strategy, percentage), rows in results.items():
        lines.append(f"| {strategy} | {percentage:g} % | {col(rows, 'miou')} | {col(rows, 'best')} | "
                     f"{col(rows, 'prior')} | {col(rows, 'geometric')} | {col(rows, 'lifting')} |")
    lines += ["", "Per seed (final mIoU %):", "", "| Strategy | Labels | " + " | ".join(f"seed {s}" for s in seeds)
              + " |", "|---|:-:|" + ":-:|" * len(seeds)]  # fmt: skip
    for (strategy, percentage), rows in results.items():
        lines.append(f"| {strategy} | {percentage:g} % | " + " | ".join(f"{100 * r['miou']:.2f}" for r in rows) + " |")
    reading = verdicts(results, fractions)
    if reading:
        lines += ["", "Against random (the hypothesis: a feature-based strategy beats it by more than one standard "
                  "deviation and narrows the spread):", "", *reading]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, help="the L3 pretraining checkpoint every cell finetunes")
    parser.add_argument("--strategies", nargs="+", default=list(STRATEGIES))
    parser.add_argument("--fractions", type=float, nargs="+", default=[1.0, 5.0], choices=sorted(EPOCHS),
                        help="label percentages")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--runs", type=Path, default=Path("runs/label_selection_study"))
    parser.add_argument("--out", type=Path, default=Path("docs/results/label_selection_study.md"))
    parser.add_argument("--rerun", action="store_true", help="select and run every cell again")
    parser.add_argument("--eval-every", type=int, help="the finetuning stage's evaluation interval (default: the "
                        "recipe's); the table reads the final evaluation")
    parser.add_argument("--smoke", action="store_true",
                        help="the tiny recipe, seed 0, one step per stage, into RUNS/smoke (page there too)")
    args = parser.parse_args()
    recipe, seeds, world = RECIPE, args.seeds, []
    if args.smoke:
        args.runs, recipe, seeds = args.runs / "smoke", SMOKE_RECIPE, [0]
        world = [f'data.cache="{args.runs / "cache"}"', "data.world.frames=8"]  # 7 training windows
        args.out = args.out if args.out != parser.get_default("out") else args.runs / "label_selection_study.md"
        args.checkpoint = smoke_checkpoint(args.runs, world)
    elif args.checkpoint is None:
        parser.error("--checkpoint: the L3 pretraining checkpoint is needed (or --smoke)")
    results: dict[tuple[str, float], list[dict[str, float]]] = {}
    for strategy in args.strategies:
        for percentage in args.fractions:
            for seed in seeds:
                cell = args.runs / f"{strategy}_{percentage:g}pct_seed{seed}"
                split = cell / "split.json"
                epochs = None if args.smoke else EPOCHS[percentage]
                overrides = [*world, *run_overrides(args.checkpoint, split, seed, epochs, args.eval_every)]
                if args.rerun or not is_current(ROOT / cell / "run", recipe, overrides):
                    print(f"{strategy} {percentage:g} % seed {seed}: selecting and finetuning", flush=True)
                    budget = f"{percentage:g}%"
                    select = split_arguments(recipe, args.checkpoint, strategy, budget, seed, split, world)
                    subprocess.run([LETSMAP, *select], cwd=ROOT, check=True)
                    timed_run(recipe, ROOT / cell / "run", overrides)
                results.setdefault((strategy, percentage), []).append(read_run(ROOT / cell / "run"))
    command = "python bench/label_selection_study.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    (ROOT / args.out).parent.mkdir(parents=True, exist_ok=True)
    text = page(results, seeds, args.fractions, recipe, args.checkpoint, command, args.smoke, args.eval_every)
    (ROOT / args.out).write_text(text, encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
