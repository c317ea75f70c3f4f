"""Sweeps: the run plan, skipping finished runs, and the mean/std table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from letsmap.experiment import failed_runs, load_sweep, plan_runs, run_sweep
from letsmap.recipe import RecipeError
from letsmap.recipe.overrides import parse_override

SWEEP = """
name = "toy sweep"
base = "base.toml"
seeds = [0, 1, 2]
seed_keys = ["stages.0.labels.set_index"]
set = ["stages.0.steps=2"]
metric = "miou"
[grid]
"stages.0.labels.fraction" = [0.01, 0.5]
"""


def fake_run(calls: list[list[str]]):
    """Metrics computed from the overrides: miou = fraction + seed / 100."""

    def run(recipe: Path, overrides: list[str], out: Path) -> dict[str, float]:
        calls.append(overrides)
        values = dict(o.split("=", 1) for o in overrides)
        return {"miou": float(values["stages.0.labels.fraction"]) + int(values["seed"]) / 100, "road": 0.5}

    return run


def test_plan_has_every_arm_and_seed(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP)
    runs = plan_runs(load_sweep(tmp_path / "sweep.toml"), tmp_path / "out")
    assert len(runs) == 6
    assert runs[0].overrides == (
        "stages.0.steps=2", "stages.0.labels.fraction=0.01", "seed=0", "stages.0.labels.set_index=0"
    )  # fmt: skip
    assert runs[5].out == tmp_path / "out" / "fraction=0.5" / "seed2"


def test_a_subset_of_seeds_and_arms_runs_and_the_table_keeps_earlier_runs(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP)
    (tmp_path / "base.toml").write_text("")
    calls: list[list[str]] = []
    run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None, seeds=[1])
    assert [dict(o.split("=", 1) for o in c)["seed"] for c in calls] == ["1", "1"]
    markdown = run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None,
                         seeds=[0, 1], arms=["fraction=0.5"])  # fmt: skip
    assert len(calls) == 3  # only fraction=0.5 seed 0 was left to run
    text = markdown.read_text()
    assert "| fraction=0.01 | 1 | 2.00 ± 0.00 |" in text  # seed 1 (0.01 + 0.01), run by the first call
    assert "| fraction=0.5 | 2 | 50.50 ± 0.71 |" in text  # seeds 0 and 1


def test_a_seed_or_an_arm_the_sweep_lacks_is_refused_by_name(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP)
    (tmp_path / "base.toml").write_text("")
    calls: list[list[str]] = []
    with pytest.raises(RecipeError) as error:
        run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None,
                  seeds=[7], arms=["fraction=0.2"])  # fmt: skip
    assert "seeds: [7] not among" in str(error.value) and "arms: ['fraction=0.2'] not among" in str(error.value)
    assert calls == []


def test_a_linked_table_value_reaches_the_recipe_as_a_table(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(
        'name = "t"\nbase = "base.toml"\n[grid]\n"data.world.rig.side_yaw_deg" = [90.0, 45.0]\n'
        '[linked."data.world.rig.side_yaw_deg"]\n"data.camera_frame_offsets" = [{ image_02 = 10 }, {}]\n'
    )
    runs = plan_runs(load_sweep(tmp_path / "sweep.toml"), tmp_path / "out")
    offsets = [[parse_override(o) for o in run.overrides if o.startswith("data.camera")] for run in runs]
    assert offsets == [[(["data", "camera_frame_offsets"], {"image_02": 10})], [(["data", "camera_frame_offsets"], {})]]
    assert [run.arm for run in runs] == ["side_yaw_deg=90.0", "side_yaw_deg=45.0"]


def test_sweep_runs_skips_finished_and_tabulates(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP)
    (tmp_path / "base.toml").write_text("")
    calls: list[list[str]] = []
    markdown = run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None)
    assert len(calls) == 6
    # a second invocation finds every result and runs nothing
    run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None)
    assert len(calls) == 6
    text = markdown.read_text()
    # fraction 0.01, seeds 0..2: miou 0.01, 0.02, 0.03 -> mean 2.00 %, std 1.00 %
    assert "| fraction=0.01 | 3 | 2.00 ± 1.00 | 50.00 ± 0.00 |" in text
    assert "| fraction=0.5 | 3 | 51.00 ± 1.00 | 50.00 ± 0.00 |" in text
    rows = list(csv.DictReader((tmp_path / "out" / "results.csv").open()))
    assert float(rows[1]["miou_mean"]) == 0.51
    record = json.loads((tmp_path / "out" / "fraction=0.5" / "seed1" / "result.json").read_text())
    assert record["metrics"]["miou"] == 0.51


def test_seed_placeholder_in_set_names_each_seeds_own_run(tmp_path: Path) -> None:
    sweep = SWEEP.replace('"stages.0.steps=2"', '"stages.0.init_from=pre/seed{seed}/final"')
    (tmp_path / "sweep.toml").write_text(sweep)
    runs = plan_runs(load_sweep(tmp_path / "sweep.toml"), tmp_path / "out")
    assert [r.overrides[0] for r in runs[:3]] == [f"stages.0.init_from=pre/seed{k}/final" for k in (0, 1, 2)]


def test_linked_keys_follow_their_grid_axis_and_arm_names_show_the_axis_only(tmp_path: Path) -> None:
    linked = SWEEP + '[linked."stages.0.labels.fraction"]\n"stages.0.epochs" = [100, 20]\n' \
        '"stages.0.schedule.milestones" = [[75, 90], [15, 18]]\n'
    (tmp_path / "sweep.toml").write_text(linked)
    runs = plan_runs(load_sweep(tmp_path / "sweep.toml"), tmp_path / "out")
    assert [r.out.parent.name for r in runs[::3]] == ["fraction=0.01", "fraction=0.5"]
    assert runs[0].arm_overrides == (
        "stages.0.labels.fraction=0.01", "stages.0.epochs=100", "stages.0.schedule.milestones=[75, 90]"
    )  # fmt: skip
    assert runs[3].arm_overrides[1:] == ("stages.0.epochs=20", "stages.0.schedule.milestones=[15, 18]")


def test_a_linked_list_must_match_its_axis(tmp_path: Path) -> None:
    (tmp_path / "short.toml").write_text(SWEEP + '[linked."stages.0.labels.fraction"]\n"stages.0.epochs" = [100]\n')
    with pytest.raises(RecipeError, match="1 values for the 2 of grid.stages.0.labels.fraction"):
        load_sweep(tmp_path / "short.toml")
    (tmp_path / "axis.toml").write_text(SWEEP + '[linked."stages.0.seed"]\n"stages.0.epochs" = [100, 20]\n')
    with pytest.raises(RecipeError, match="not a key of"):
        load_sweep(tmp_path / "axis.toml")


def test_a_result_made_with_other_overrides_is_refused_naming_its_folder(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP)
    (tmp_path / "base.toml").write_text("")
    calls: list[list[str]] = []
    run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None)
    (tmp_path / "sweep.toml").write_text(SWEEP.replace("stages.0.steps=2", "stages.0.steps=3"))
    with pytest.raises(RecipeError, match=r"fraction=0\.01[/\\]seed0: holds a run with other overrides"):
        run_sweep(tmp_path / "sweep.toml", tmp_path / "out", fake_run(calls), log=lambda _: None)
    assert len(calls) == 6  # nothing ran, and the first sweep's table was not reprinted as the second's


@pytest.mark.parametrize(
    ("change", "named"),
    [
        (("seeds = [0, 1, 2]", "seeds = [0, 1, 1]"), "seeds: 1 is listed twice"),
        (("[0.01, 0.5]", "[0.01, 0.01]"), r"grid\.stages\.0\.labels\.fraction: 0\.01 is listed twice"),
        (("[0.01, 0.5]", "[]"), r"grid\.stages\.0\.labels\.fraction: no values"),
    ],
)
def test_duplicate_seeds_or_values_and_empty_grids_are_refused_when_read(
    tmp_path: Path, change: tuple[str, str], named: str
) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP.replace(*change))
    with pytest.raises(RecipeError, match=named):
        load_sweep(tmp_path / "sweep.toml")


def test_a_failed_run_is_recorded_and_the_others_still_run(tmp_path: Path) -> None:
    (tmp_path / "sweep.toml").write_text(SWEEP)
    (tmp_path / "base.toml").write_text("")
    calls: list[list[str]] = []
    inner = fake_run(calls)

    def diverging(recipe: Path, overrides: list[str], out: Path) -> dict[str, float]:
        if "stages.0.labels.fraction=0.5" in overrides and "seed=1" in overrides:
            raise RuntimeError("loss diverged at step 7")
        return inner(recipe, overrides, out)

    markdown = run_sweep(tmp_path / "sweep.toml", tmp_path / "out", diverging, log=lambda _: None)
    assert len(calls) == 5  # every other run went on
    row = next(line for line in markdown.read_text().splitlines() if line.startswith("| fraction=0.5 "))
    assert "| 2 |" in row and "seed 1: RuntimeError: loss diverged at step 7" in row
    assert failed_runs(tmp_path / "sweep.toml", tmp_path / "out") == ["fraction=0.5 seed 1"]
    # a later invocation retries the failed run only
    run_sweep(tmp_path / "sweep.toml", tmp_path / "out", inner, log=lambda _: None)
    assert len(calls) == 6 and failed_runs(tmp_path / "sweep.toml", tmp_path / "out") == []
