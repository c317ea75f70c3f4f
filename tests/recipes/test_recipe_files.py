"""Every recipe under recipes/ validates, as itself and against ``letsmap schema``; every sweep's grid does too.

Sweep files (``*.sweep.toml``) are checked as sweeps, then their base recipe is validated with the
overrides of every planned run (each grid point x seed), so a grid key that names no field fails here.
"""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import jsonschema
import pytest

from letsmap.engine.preflight import check_label_extent
from letsmap.experiment import load_sweep, plan_runs
from letsmap.model import grid_spec
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_raw, load_recipe, recipe_schema
from letsmap.registry import Registry
from tests.recipes.recipe_files import PAPER, label, recipe_files, run_command, sweep_files

RECIPES = recipe_files()
SWEEPS = sweep_files()


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


def test_the_paper_folder_holds_recipes_and_sweeps() -> None:
    assert len(recipe_files(PAPER)) >= 10 and len(sweep_files(PAPER)) >= 5


@pytest.mark.parametrize("path", RECIPES + SWEEPS, ids=label)
def test_first_line_is_the_exact_run_command(path: Path) -> None:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    command = f"# {run_command(path)}"
    assert first == command or first.startswith(command + " "), f"{label(path)}: first line must be '{command}'"


def test_every_file_the_paper_readme_names_exists() -> None:
    """recipes/paper/README.md maps the paper's rows to files: each named recipe or sweep is on disk (paths are
    relative to recipes/paper/, its kitti360/, kitti360/baselines/ or kitti360/ablations/, as the README's sections
    write them, or to the repository)."""
    text = (PAPER / "README.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`([\w/.-]+\.toml)`", text))
    kitti360 = PAPER / "kitti360"
    folders = (PAPER, kitti360, kitti360 / "baselines", kitti360 / "ablations", PAPER.parent.parent)
    missing = sorted(name for name in named if not any((folder / name).is_file() for folder in folders))
    assert len(named) > 30 and not missing, missing


@pytest.mark.parametrize("path", RECIPES, ids=label)
def test_recipe_validates(path: Path, registry: Registry) -> None:
    load_recipe(path, registry)  # raises RecipeError listing every problem


@pytest.mark.parametrize("path", SWEEPS, ids=label)
def test_sweep_and_every_run_of_its_grid_validate(path: Path, registry: Registry) -> None:
    sweep = load_sweep(path)
    base = (path.parent / sweep.base).resolve()
    assert base.is_file(), f"{label(path)}: base recipe {sweep.base} not found"
    runs = plan_runs(sweep, Path("unused"))
    assert len({run.arm for run in runs}) == max(1, _grid_size(sweep.grid))
    for run in runs:
        recipe = load_recipe(base, registry, run.overrides).recipe
        assert recipe.seed == run.seed


FIXED_SPLIT_SWEEPS = sorted((PAPER / "kitti360").rglob("*skyeye_split*.sweep.toml"))


def test_tab_s4_has_a_fixed_split_sweep_per_model_row() -> None:
    """LetsMap with and without pretraining, PoBEV, SkyEye."""
    assert len(FIXED_SPLIT_SWEEPS) == 4, FIXED_SPLIT_SWEEPS


def schedules_by_label_set(path: Path, registry: Registry) -> dict[object, tuple[float | None, list[int]]]:
    """(epochs, milestones) of the first stage of each run of the sweep at ``path``, keyed by its label set:
    the fixed set's name, or the fraction."""
    sweep = load_sweep(path)
    base = (path.parent / sweep.base).resolve()
    schedules = {}
    for run in plan_runs(sweep, Path("unused")):
        stage = load_recipe(base, registry, run.overrides).recipe.stages[0]
        labels = stage.labels.fixed_name if stage.labels.mode == "fixed" else stage.labels.fraction
        schedules[labels] = (stage.epochs, stage.schedule.milestones)
    return schedules


@pytest.mark.parametrize("path", FIXED_SPLIT_SWEEPS, ids=label)
def test_the_fixed_split_sweeps_tie_tab_s4_epochs_to_each_split(path: Path, registry: Registry) -> None:
    """Tab. S4: SkyEye's fixed sets train_1 / train_10 / train_50, 100 / 50 / 30 epochs, for every model row."""
    assert schedules_by_label_set(path, registry) == {
        "train_1": (100, [75, 90]), "train_10": (50, [40, 45]), "train_50": (30, [23, 27])
    }


def _grid_size(grid: dict[str, list[object]]) -> int:
    size = 1
    for values in grid.values():
        size *= len(values)
    return size


@pytest.mark.parametrize("path", RECIPES, ids=label)
def test_recipe_matches_the_json_schema(path: Path, registry: Registry) -> None:
    validator = jsonschema.Draft202012Validator(recipe_schema(registry))
    problems = [f"{'.'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(load_raw(path))]
    assert not problems, "\n".join(problems)


def test_the_schema_rejects_what_validation_rejects(registry: Registry) -> None:
    validator = jsonschema.Draft202012Validator(recipe_schema(registry))
    raw = load_raw(PAPER / "kitti360" / "pretrain.toml")
    assert not list(validator.iter_errors(raw))
    raw["model"]["backbone"]["kind"] = "dinov3"
    raw["stages"][0]["pretext"][1]["mask_ratio"] = 1.5
    raw["data"]["camera"] = ["image_00"]
    assert len(list(validator.iter_errors(raw))) == 3


def test_the_label_fraction_sweeps_tie_tab3_epochs_to_each_fraction(registry: Registry) -> None:
    """Tab. 3: 100 / 80 / 50 / 30 / 20 epochs for 1 / 5 / 10 / 50 / 100 % of the labels."""
    assert schedules_by_label_set(PAPER / "kitti360" / "labels.sweep.toml", registry) == {
        0.01: (100, [75, 90]), 0.05: (80, [60, 72]), 0.1: (50, [40, 45]), 0.5: (30, [23, 27]), 1.0: (20, [15, 18])
    }


def test_paper_bev_losses_are_skyeyes_weighted_ce_with_ohem(registry: Registry) -> None:
    """Every finetuning stage of the paper recipes: class weights (KITTI-360) and OHEM 0.25, as SkyEye / PanopticBEV."""
    for path in recipe_files(PAPER):
        recipe = load_recipe(path, registry).recipe
        for stage in recipe.stages:
            for pretext in (p for p in stage.pretext if p.kind == "bev_ce"):
                weights = "skyeye_kitti360" if recipe.data.kind == "kitti360" else None
                assert (pretext.class_weights, pretext.ohem) == (weights, 0.25), f"{label(path)}: {stage.name}"


def test_paper_training_windows_get_skyeyes_colour_jitter_and_no_flip(registry: Registry) -> None:
    for path in recipe_files(PAPER):
        augment = load_recipe(path, registry).recipe.data.augment
        jitter = augment.colour_jitter
        assert (jitter.brightness, jitter.contrast, jitter.saturation) == ((0.8, 1.2), (0.8, 1.2), (1.0, 1.0))
        assert augment.horizontal_flip == 0.0, label(path)


def test_paper_rgb_heads_see_a_few_mask_patches(registry: Registry) -> None:
    """T-MAE's head must see past a masked 28 px patch: at least three patches at the semantic stride 8."""
    for path in recipe_files(PAPER):
        recipe = load_recipe(path, registry).recipe
        rgb = recipe.model.heads.get("rgb")
        if rgb is not None:
            assert rgb.receptive_field() * 8 >= 3 * 28, label(path)


@pytest.mark.parametrize(("dataset", "stored"), [("kitti360", (768, 704)), ("nuscenes", (896, 768))])
def test_paper_grids_cover_their_own_label_extent(dataset: str, stored: tuple[int, int], registry: Registry) -> None:
    """SkyEye's / PanopticBEV's label rasters (lateral x forward px) after the recipe's crop, against its grid."""
    recipe = load_recipe(PAPER / dataset / "pretrain.toml", registry).recipe
    labels = recipe.data.bev.spec(recipe.data.bev.shape(stored, Path("metadata_ortho.bin")))
    grid = grid_spec(recipe.model.voxel_grid)
    check_label_extent(SimpleNamespace(bev_extent=lambda: labels), grid)  # raises on a mismatch
    assert (grid.nx, grid.nz) == (stored[0] // 8, stored[1] // 8)  # voxels of 8 label pixels
