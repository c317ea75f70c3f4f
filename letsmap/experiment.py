"""Sweeps: one base recipe, a grid of overrides and seeds, run one by one, compared in one table.

A sweep file (TOML or JSON)::

    name = "labels"                                   # the table's title
    base = "../kitti360/finetune.toml"               # relative to the sweep file
    seeds = [0, 1, 2]                                 # each sets the recipe's ``seed``
    seed_keys = ["stages.1.labels.set_index"]         # optional: also set to the seed's index
    set = ["stages.0.steps=10"]                       # optional: overrides for every run ({seed} = the seed)
    metric = "miou"                                   # the first metric column (rows keep the grid order)
    [grid]                                            # every combination is one arm
    "stages.1.labels.fraction" = [0.01, 0.1]
    [linked."stages.1.labels.fraction"]               # optional: keys that follow a grid axis
    "stages.1.epochs" = [100, 50]                     # value i goes with the axis' value i

A ``linked`` key is set in every arm to the entry at the index of its axis' value, so one axis can
carry several settings (Tab. 3's epochs per label fraction); arm names show the axis only.

Each run writes into ``OUT/<arm>/seed<k>/``; a run whose ``result.json`` exists is skipped, so an
interrupted sweep resumes where it stopped. ``{seed}`` in a ``set`` entry is replaced by the run's
seed, so each seed can start from its own earlier run (``stages.0.init_from=runs/pre/seed{seed}/...``).
The results are collected into ``OUT/results.md`` and ``OUT/results.csv``: one row per arm, mean
and standard deviation over seeds per metric.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from letsmap.engine.run_folder import temporary_path
from letsmap.recipe import RecipeError, read_recipe_file

RunFunction = Callable[[Path, list[str], Path], Mapping[str, float]]  # (recipe, overrides, out) -> metrics
CheckFunction = Callable[[Path, list[str]], None]  # (recipe, overrides); raises RecipeError


class SweepConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str
    base: str
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    seed_keys: list[str] = Field(default_factory=list)
    set: list[str] = Field(default_factory=list)
    metric: str = "miou"
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    linked: dict[str, dict[str, list[Any]]] = Field(default_factory=dict)  # grid key -> {key: one value per value}
    columns: list[str] | None = None  # metrics shown, in order (default: every metric of the first run)

    @model_validator(mode="after")
    def _linked_follow_grid_axes(self) -> SweepConfig:
        for axis, keys in self.linked.items():
            if axis not in self.grid:
                raise ValueError(f"linked.{axis}: not a key of [grid] ({sorted(self.grid)})")
            for key, values in keys.items():
                if len(values) != len(self.grid[axis]):
                    raise ValueError(
                        f"linked.{axis}.{key}: {len(values)} values for the {len(self.grid[axis])} of grid.{axis}"
                    )
        return self


@dataclass(frozen=True)
class SweepRun:
    """One (arm, seed) pair: its overrides and output folder."""

    arm: str
    arm_overrides: tuple[str, ...]
    seed: int
    overrides: tuple[str, ...]
    out: Path


def load_sweep(path: Path) -> SweepConfig:
    """Read and validate a sweep file."""
    try:
        return SweepConfig.model_validate(read_recipe_file(path))
    except ValidationError as error:
        problems = [f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in error.errors(include_url=False)]
        raise RecipeError(path, problems) from None


def _arm_name(assignment: Sequence[tuple[str, Any]]) -> str:
    if not assignment:
        return "base"
    text = "_".join(f"{key.split('.')[-1]}={value}" for key, value in assignment)
    return re.sub(r"[^A-Za-z0-9_.=-]+", "-", text)


def plan_runs(sweep: SweepConfig, out: Path) -> list[SweepRun]:
    """Every (arm, seed) combination in a stable order."""
    keys = list(sweep.grid)
    runs = []
    for indices in itertools.product(*(range(len(sweep.grid[k])) for k in keys)) if keys else [()]:
        assignment = [(k, sweep.grid[k][i]) for k, i in zip(keys, indices, strict=True)]
        arm = _arm_name(assignment)
        followers = [(key, values[i]) for k, i in zip(keys, indices, strict=True)
                     for key, values in sweep.linked.get(k, {}).items()]  # fmt: skip
        arm_overrides = tuple(f"{k}={json.dumps(v)}" for k, v in (*assignment, *followers))
        for index, seed in enumerate(sweep.seeds):
            seed_overrides = (f"seed={seed}", *(f"{k}={index}" for k in sweep.seed_keys))
            shared = tuple(entry.replace("{seed}", str(seed)) for entry in sweep.set)
            runs.append(
                SweepRun(
                    arm=arm,
                    arm_overrides=arm_overrides,
                    seed=seed,
                    overrides=(*shared, *arm_overrides, *seed_overrides),
                    out=out / arm / f"seed{seed}",
                )
            )
    return runs


def run_sweep(
    sweep_path: Path,
    out: Path,
    run: RunFunction,
    log: Callable[[str], None] = print,
    check: CheckFunction | None = None,
) -> Path:
    """Run every pending run of a sweep, then write the comparison table; returns the Markdown path.

    With ``check``, every pending run is checked before the first one starts (a bad grid point
    found after hours of training the others wastes them); one RecipeError lists all problems.
    """
    sweep = load_sweep(sweep_path)
    base = (sweep_path.parent / sweep.base).resolve()
    runs = plan_runs(sweep, out)
    pending = [item for item in runs if not (item.out / "result.json").is_file()]
    problems = []
    for item in pending if check is not None else []:
        try:
            check(base, list(item.overrides))
        except RecipeError as error:
            problems += [f"{item.arm} seed {item.seed}: {p}" for p in error.problems]
    if problems:
        raise RecipeError(sweep_path, problems)
    for i, item in enumerate(runs, 1):
        result_file = item.out / "result.json"
        if result_file.is_file():
            log(f"[{i}/{len(runs)}] {item.arm} seed {item.seed}: done before, skipped")
            continue
        log(f"[{i}/{len(runs)}] {item.arm} seed {item.seed}: running")
        metrics = dict(run(base, list(item.overrides), item.out))
        record = {"arm": item.arm, "seed": item.seed, "overrides": list(item.overrides), "metrics": metrics}
        item.out.mkdir(parents=True, exist_ok=True)
        temporary = temporary_path(result_file)
        temporary.write_text(json.dumps(record, indent=2))
        temporary.replace(result_file)
    return write_table(sweep, runs, out)


@dataclass(frozen=True)
class ArmSummary:
    arm: str
    overrides: tuple[str, ...]
    n: int
    mean: dict[str, float]
    std: dict[str, float]


def summarise(runs: Sequence[SweepRun]) -> list[ArmSummary]:
    """Mean and (sample) standard deviation over seeds of every metric, per arm."""
    by_arm: dict[str, list[dict[str, float]]] = {}
    overrides: dict[str, tuple[str, ...]] = {}
    for item in runs:
        record = json.loads((item.out / "result.json").read_text())
        by_arm.setdefault(item.arm, []).append(record["metrics"])
        overrides[item.arm] = item.arm_overrides
    summaries = []
    for arm, results in by_arm.items():
        names = list(results[0])
        mean = {k: statistics.fmean(r[k] for r in results) for k in names}
        std = {k: statistics.stdev([r[k] for r in results]) if len(results) > 1 else 0.0 for k in names}
        summaries.append(ArmSummary(arm, overrides[arm], len(results), mean, std))
    return summaries


def write_table(sweep: SweepConfig, runs: Sequence[SweepRun], out: Path) -> Path:
    """Markdown and CSV tables: one row per arm, ``mean ± std`` per metric (values in %, as the paper)."""
    summaries = summarise(runs)
    columns = sweep.columns or [sweep.metric, *[k for k in summaries[0].mean if k != sweep.metric]]
    header = ["arm", "seeds", *columns]
    lines = [f"# {sweep.name}", "", f"Mean ± std over seeds {sweep.seeds}; values ×100.", ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    rows = []
    for s in summaries:
        cells = [f"{100 * s.mean[c]:.2f} ± {100 * s.std[c]:.2f}" if c in s.mean else "n/a" for c in columns]
        lines.append("| " + " | ".join([s.arm, str(s.n), *cells]) + " |")
        rows.append(
            {"arm": s.arm, "seeds": s.n, **{f"{c}_mean": s.mean.get(c, math.nan) for c in columns},
             **{f"{c}_std": s.std.get(c, math.nan) for c in columns}}
        )  # fmt: skip
    markdown = out / "results.md"
    out.mkdir(parents=True, exist_ok=True)
    markdown.write_text("\n".join(lines) + "\n")
    with (out / "results.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return markdown
