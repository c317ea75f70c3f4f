"""Recipes that compose: ``extends`` with another kind of a slot, ``unset``, stages merged by name, --set by name."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from letsmap.cli import app
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import RecipeError, apply_overrides, load_raw, load_recipe
from letsmap.registry import Registry

QUICKSTART = Path(__file__).resolve().parents[2] / "recipes" / "quickstart.toml"


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


def child(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "child.toml"
    path.write_text(f'extends = "{QUICKSTART}"\nname = "child"\n{body}', encoding="utf-8")
    return path


def test_a_table_of_another_kind_replaces_the_inherited_one(tmp_path: Path, registry: Registry) -> None:
    """The issue's case: the BiFPN's ``repeats`` is not inherited by a masked-conv adapter."""
    path = child(tmp_path, '[model.geometric.adapter]\nkind = "masked_conv"\nwidth = 16\n')
    assert load_raw(path)["model"]["geometric"]["adapter"] == {"kind": "masked_conv", "width": 16}
    result = CliRunner().invoke(app, ["--no-plugins", "recipe", "validate", str(path)])
    assert result.exit_code == 0, result.output


def test_a_table_of_the_same_kind_or_without_one_merges(tmp_path: Path) -> None:
    path = child(tmp_path, '[model.geometric.adapter]\nrepeats = 1\n[model.backbone]\nkind = "resnet"\n')
    model = load_raw(path)["model"]
    assert model["geometric"]["adapter"] == {"kind": "bifpn", "width": 32, "repeats": 1}
    assert model["backbone"]["finest_stride"] == 2  # inherited: the kind did not change


def test_stages_merge_by_name_and_keep_their_order(tmp_path: Path) -> None:
    body = '[[stages]]\nname = "finetune"\nepochs = 3\n'
    body += '[[stages]]\nname = "probe"\nmode = "finetune"\npretext = ["bev_ce"]\n'
    stages = load_raw(child(tmp_path, body))["stages"]
    assert [s["name"] for s in stages] == ["pretrain", "finetune", "probe"]
    base = load_raw(QUICKSTART)["stages"]
    assert stages[0] == base[0] and stages[1] == {**base[1], "epochs": 3}
    first = '[[stages]]\nname = "warmup"\nmode = "pretrain"\npretext = ["photometric"]\n[[stages]]\nname = "pretrain"\n'
    assert [s["name"] for s in load_raw(child(tmp_path, first))["stages"]] == ["warmup", "pretrain", "finetune"]


def test_unset_removes_inherited_keys_and_stages(tmp_path: Path, registry: Registry) -> None:
    path = child(tmp_path, 'unset = ["stages.pretrain", "stages.finetune.init_from", "model.geometric"]\n')
    raw = load_raw(path)
    assert [s["name"] for s in raw["stages"]] == ["finetune"] and "init_from" not in raw["stages"][0]
    assert "geometric" not in raw["model"]


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('unset = ["model.nothing"]\n', "unset: 'model.nothing' is not in the recipe it extends"),
        ('unset = ["stages.nothing.epochs"]\n', "unset: 'stages.nothing' names no stage or index"),
        ("unset = \"model\"\n", "unset: must be a list of dotted key paths"),
        ('[[stages]]\nname = "a"\n[[stages]]\nname = "a"\n', "stages: the name 'a' is given to more than one stage"),
    ],
)
def test_bad_composition_names_the_file_and_the_key(tmp_path: Path, body: str, message: str) -> None:
    path = child(tmp_path, body)
    with pytest.raises(RecipeError, match=message) as error:
        load_raw(path)
    assert str(path) in str(error.value)


def test_unset_needs_a_recipe_to_extend(tmp_path: Path) -> None:
    path = tmp_path / "alone.toml"
    path.write_text('unset = ["model"]\n', encoding="utf-8")
    with pytest.raises(RecipeError, match="this one extends none"):
        load_raw(path)


def test_set_finds_a_stage_by_name(registry: Registry) -> None:
    raw = apply_overrides(load_raw(QUICKSTART), ["stages.finetune.epochs=7"])
    assert raw["stages"][1]["epochs"] == 7
    assert load_recipe(QUICKSTART, registry, ["stages.pretrain.steps=5"]).recipe.stages[0].steps == 5
    with pytest.raises(ValueError, match="'nothing' is no index or stage name"):
        apply_overrides(load_raw(QUICKSTART), ["stages.nothing.epochs=7"])
