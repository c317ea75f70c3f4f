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

Each run writes into ``OUT/<arm>/seed<k>/``; a run whose ``result.json`` exists and whose ``recipe.json``
is the recipe the sweep resolves to now is skipped, so an interrupted sweep resumes where it stopped; one
made with another recipe (another sweep into the same folder, or a base recipe edited since) is refused
before anything runs, naming the folder and the fields that differ (``letsmap.recipe.drift``). Without a
``drift`` function (tests with fake runs) the check compares the overrides only. Duplicate
seeds or grid values and empty grid lists are refused when the sweep is read. A run that fails (for
instance a diverged loss) is recorded in ``failed.json`` beside it and in the table; the other runs go
on, and ``letsmap experiment run`` exits 1. ``{seed}`` in a ``set`` entry is replaced by the run's seed,
so each seed can start from its own earlier run (``stages.0.init_from=runs/pre/seed{seed}/...``).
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
from letsmap.recipe import RecipeError, describe_differences, read_recipe_file
from letsmap.recipe.overrides import override_value

RunFunction = Callable[[Path, list[str], Path], Mapping[str, float]]  # (recipe, overrides, out) -> metrics
CheckFunction = Callable[[Path, list[str]], None]  # (recipe, overrides); raises RecipeError
DriftFunction = Callable[[Path, list[str], Path], list[str]]  # (recipe, overrides, a run's recipe.json) -> differences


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
    def _no_duplicates(self) -> SweepConfig:
        problems = [f"seeds: {seed} is listed twice" for seed in _repeated(self.seeds)]
        for key, values in self.grid.items():
            if not values:
                problems.append(f"grid.{key}: no values (give at least one, or leave the key out)")
            problems += [f"grid.{key}: {value} is listed twice" for value in _repeated(values)]
        if problems:
            raise ValueError("; ".join(problems))
        return self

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


def _repeated(values: Sequence[Any]) -> list[str]:
    """The values (as JSON) that occur more than once."""
    seen: dict[str, int] = {}
    for value in values:
        key = json.dumps(value, sort_keys=True)
        seen[key] = seen.get(key, 0) + 1
    return [key for key, count in seen.items() if count > 1]


SWEEP_SUFFIXES = (".sweep.toml", ".sweep.json")  # how ``recipe validate`` tells a sweep from a recipe


def is_sweep_file(path: Path) -> bool:
    return path.name.endswith(SWEEP_SUFFIXES)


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
        arm_overrides = tuple(f"{k}={override_value(v)}" for k, v in (*assignment, *followers))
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


def check_sweep(
    sweep_path: Path,
    out: Path,
    check: CheckFunction | None = None,
    seeds: Sequence[int] | None = None,
    arms: Sequence[str] | None = None,
    drift: DriftFunction | None = None,
) -> tuple[SweepConfig, list[SweepRun]]:
    """The sweep and its planned runs (only those of ``seeds`` and ``arms`` where given), after the checks
    ``run_sweep`` makes before the first run: no result in ``out`` made with another recipe (``drift``) or
    other overrides (without it), and (with ``check``) every pending run's recipe; one RecipeError lists
    every problem, a seed or an arm the sweep does not have included."""
    sweep = load_sweep(sweep_path)
    base = (sweep_path.parent / sweep.base).resolve()
    planned = plan_runs(sweep, out)
    problems = []
    if seeds is not None and (unknown := sorted(set(seeds) - set(sweep.seeds))):
        problems.append(f"seeds: {unknown} not among the sweep's seeds {sweep.seeds}")
    names = list(dict.fromkeys(item.arm for item in planned))
    if arms is not None and (unknown_arms := sorted(set(arms) - set(names))):
        problems.append(f"arms: {unknown_arms} not among the sweep's arms {names}")
    if problems:
        raise RecipeError(sweep_path, problems)
    runs = [item for item in planned if (seeds is None or item.seed in seeds) and (arms is None or item.arm in arms)]
    problems = [problem for item in runs if (problem := _foreign_result(item, base, drift)) is not None]
    if problems:
        raise RecipeError(sweep_path, problems)
    pending = [item for item in runs if not (item.out / "result.json").is_file()]
    for item in pending if check is not None else []:
        try:
            check(base, list(item.overrides))
        except RecipeError as error:
            problems += [f"{item.arm} seed {item.seed}: {p}" for p in error.problems]
    if problems:
        raise RecipeError(sweep_path, problems)
    return sweep, runs


def run_sweep(
    sweep_path: Path,
    out: Path,
    run: RunFunction,
    log: Callable[[str], None] = print,
    check: CheckFunction | None = None,
    seeds: Sequence[int] | None = None,
    arms: Sequence[str] | None = None,
    drift: DriftFunction | None = None,
) -> Path:
    """Run every pending run of a sweep (of ``seeds`` and ``arms`` only, where given), then write the
    comparison table over every run that finished; returns the Markdown path.

    With ``check``, every pending run is checked before the first one starts (a bad grid point
    found after hours of training the others wastes them); one RecipeError lists all problems.
    """
    sweep, runs = check_sweep(sweep_path, out, check, seeds, arms, drift)
    base = (sweep_path.parent / sweep.base).resolve()
    for i, item in enumerate(runs, 1):
        result_file = item.out / "result.json"
        if result_file.is_file():
            log(f"[{i}/{len(runs)}] {item.arm} seed {item.seed}: done before, skipped")
            continue
        log(f"[{i}/{len(runs)}] {item.arm} seed {item.seed}: running")
        record: dict[str, Any] = {"arm": item.arm, "seed": item.seed, "overrides": list(item.overrides)}
        failed_file = item.out / FAILED
        try:
            record["metrics"] = dict(run(base, list(item.overrides), item.out))
        except Exception as error:  # noqa: BLE001 - one failed run is recorded; the sweep goes on
            log(f"[{i}/{len(runs)}] {item.arm} seed {item.seed}: failed: {error}")
            _write_json(failed_file, {**record, "error": f"{type(error).__name__}: {error}"})
            continue
        failed_file.unlink(missing_ok=True)
        _write_json(result_file, record)
    return write_table(sweep, plan_runs(sweep, out), out)


FAILED = "failed.json"


def failed_runs(sweep_path: Path, out: Path) -> list[str]:
    """``"<arm> seed K"`` for every planned run of the sweep whose last attempt failed."""
    return [f"{item.arm} seed {item.seed}" for item in plan_runs(load_sweep(sweep_path), out)
            if (item.out / FAILED).is_file() and not (item.out / "result.json").is_file()]


def _write_json(path: Path, record: Mapping[str, Any]) -> None:
    """Write through a temporary file beside ``path``, so a half-written record never stays behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_path(path)
    temporary.write_text(json.dumps(record, indent=2))
    temporary.replace(path)


def _foreign_result(item: SweepRun, base: Path, drift: DriftFunction | None) -> str | None:
    """A problem if the run's folder holds a result made with another recipe than this sweep's now (``drift``),
    or with other overrides (without it)."""
    result_file = item.out / "result.json"
    if not result_file.is_file():
        return None
    try:
        kept = json.loads(result_file.read_text()).get("overrides")  # read even with drift: a damaged result
    except (json.JSONDecodeError, AttributeError, OSError) as error:
        return f"{result_file}: not a sweep result ({error}); delete it or use another --out"
    if drift is not None:
        stored = item.out / "recipe.json"
        if not stored.is_file():
            return f"{item.out}: holds a result but no recipe.json, so what made it is unknown; delete that folder"
        differences = drift(base, list(item.overrides), stored)
        if differences:
            return (f"{item.out}: finished with another recipe than this sweep resolves to now "
                    f"({describe_differences(differences)}); delete that folder to run it again, or use another --out")
        return None
    if kept != list(item.overrides):
        return (f"{item.out}: holds a run with other overrides ({kept}) than this sweep's {list(item.overrides)}; "
                "use another --out or delete that folder")
    return None


@dataclass(frozen=True)
class ArmSummary:
    arm: str
    overrides: tuple[str, ...]
    n: int
    mean: dict[str, float]
    std: dict[str, float]
    failed: tuple[str, ...] = ()  # "seed K: error" for each seed whose run failed


def summarise(runs: Sequence[SweepRun]) -> list[ArmSummary]:
    """Mean and (sample) standard deviation over the finished seeds of every metric, per arm; the seeds
    whose run failed are listed with their errors."""
    by_arm: dict[str, list[dict[str, float]]] = {}
    failed: dict[str, list[str]] = {}
    overrides: dict[str, tuple[str, ...]] = {}
    for item in runs:
        by_arm.setdefault(item.arm, [])
        failed.setdefault(item.arm, [])
        overrides[item.arm] = item.arm_overrides
        if (item.out / "result.json").is_file():
            by_arm[item.arm].append(json.loads((item.out / "result.json").read_text())["metrics"])
        elif (item.out / FAILED).is_file():
            failed[item.arm].append(f"seed {item.seed}: {json.loads((item.out / FAILED).read_text())['error']}")
    summaries = []
    for arm, results in by_arm.items():
        if not results:
            summaries.append(ArmSummary(arm, overrides[arm], 0, {}, {}, tuple(failed[arm])))
            continue
        names = list(results[0])
        mean = {k: statistics.fmean(r[k] for r in results) for k in names}
        std = {k: statistics.stdev([r[k] for r in results]) if len(results) > 1 else 0.0 for k in names}
        summaries.append(ArmSummary(arm, overrides[arm], len(results), mean, std, tuple(failed[arm])))
    return summaries


def write_table(sweep: SweepConfig, runs: Sequence[SweepRun], out: Path) -> Path:
    """Markdown and CSV tables: one row per arm, ``mean ± std`` per metric (values in %, as the paper)."""
    summaries = summarise(runs)
    first = next((s.mean for s in summaries if s.mean), {})
    columns = sweep.columns or [sweep.metric, *[k for k in first if k != sweep.metric]]
    header = ["arm", "seeds", *columns, "failed"]
    lines = [f"# {sweep.name}", "", f"Mean ± std over the finished runs of seeds {sweep.seeds} (column seeds: how "
             "many); values ×100.", ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    rows = []
    for s in summaries:
        cells = [f"{100 * s.mean[c]:.2f} ± {100 * s.std[c]:.2f}" if c in s.mean else "n/a" for c in columns]
        failures = "; ".join(s.failed).replace("|", "/").replace("\n", " ") or "-"
        lines.append("| " + " | ".join([s.arm, str(s.n), *cells, failures]) + " |")
        rows.append(
            {"arm": s.arm, "seeds": s.n, **{f"{c}_mean": s.mean.get(c, math.nan) for c in columns},
             **{f"{c}_std": s.std.get(c, math.nan) for c in columns}, "failed": len(s.failed)}
        )  # fmt: skip
    markdown = out / "results.md"
    out.mkdir(parents=True, exist_ok=True)
    markdown.write_text("\n".join(lines) + "\n")
    with (out / "results.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return markdown
