"""Recipes: discriminated slot unions, one report of every error, extends, overrides, formats."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import tomli_w

from letsmap.recipe import RecipeError, apply_overrides, deep_merge, load_recipe, recipe_schema, validate_recipe
from tests.core.recipe_fixtures import toy_plugins_loaded, toy_recipe


@pytest.fixture(scope="module")
def registry():
    return toy_plugins_loaded().registry


def test_valid_recipe_builds_typed_configs(registry) -> None:
    recipe = validate_recipe(toy_recipe(), registry)
    assert type(recipe.model.backbone).__name__ == "ToyToy_BackboneConfig"
    assert recipe.model.backbone.depth == 2
    assert recipe.stages[0].optimizer.name == "sgd" and recipe.stages[0].optimizer.momentum == 0.9
    assert recipe.model.semantic is None


def test_second_kind_of_a_slot_is_picked_by_the_discriminator(registry) -> None:
    data = toy_recipe()
    data["model"]["backbone"] = {"kind": "toy_backbone_b"}
    assert validate_recipe(data, registry).model.backbone.depth == 3


def test_one_report_names_misspelled_kind_unknown_field_and_wrong_type(registry) -> None:
    data = toy_recipe()
    data["model"]["backbone"] = {"kind": "toy_backbon"}
    data["model"]["lifting"]["bogus"] = 1
    data["model"]["geometric"]["adapter"]["width"] = "wide"
    with pytest.raises(RecipeError) as info:
        validate_recipe(data, registry, "my.toml")
    problems = info.value.problems
    assert len(problems) == 3
    text = str(info.value)
    assert "my.toml: model.backbone.kind: unknown backbone kind 'toy_backbon'" in text
    assert re.search(r"valid kinds: [^;]*toy_backbone, toy_backbone_b; did you mean 'toy_backbone'\?", text)
    assert "my.toml: model.lifting.bogus: Extra inputs are not permitted" in text
    assert "my.toml: model.geometric.adapter.width: Input should be a valid integer" in text


def test_misspelled_kind_in_a_list_and_a_dict_slot(registry) -> None:
    data = toy_recipe()
    data["stages"][0]["pretext"][0]["kind"] = "toy_pretxt"
    data["model"]["heads"]["bev"]["kind"] = "toy_hed"
    with pytest.raises(RecipeError) as info:
        validate_recipe(data, registry)
    text = str(info.value)
    pattern = r"stages\.0\.pretext\.0\.kind: unknown pretext kind 'toy_pretxt'; valid kinds: [^;]*toy_pretext"
    assert re.search(pattern, text)
    assert re.search(r"model\.heads\.bev\.kind: unknown head kind 'toy_hed'; valid kinds: [^;]*toy_head", text)


def test_extends_resolves_relative_to_the_file_and_merges_tables(tmp_path: Path, registry) -> None:
    (tmp_path / "base").mkdir()
    (tmp_path / "base" / "base.toml").write_text(tomli_w.dumps(toy_recipe()))
    child = {"extends": "base/base.toml", "name": "child", "model": {"backbone": {"depth": 7}}}
    (tmp_path / "child.toml").write_text(tomli_w.dumps(child))
    loaded = load_recipe(tmp_path / "child.toml", registry)
    assert loaded.recipe.name == "child"
    assert loaded.recipe.model.backbone.depth == 7
    assert loaded.recipe.model.backbone.kind == "toy_backbone"  # kept from the base


def test_circular_extends_is_an_error(tmp_path: Path, registry) -> None:
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(RecipeError, match="circular extends"):
        load_recipe(tmp_path / "a.toml", registry)


def test_json_recipe_and_overrides(tmp_path: Path, registry) -> None:
    path = tmp_path / "r.json"
    path.write_text(json.dumps(toy_recipe()))
    loaded = load_recipe(path, registry, ["stages.0.epochs=3", "model.backbone.depth=5", "name=renamed"])
    assert loaded.recipe.stages[0].epochs == 3
    assert loaded.recipe.model.backbone.depth == 5
    assert loaded.recipe.name == "renamed"


def test_override_errors_are_reported(tmp_path: Path, registry) -> None:
    path = tmp_path / "r.json"
    path.write_text(json.dumps(toy_recipe()))
    with pytest.raises(RecipeError, match="is no index or stage name of a list of 1"):
        load_recipe(path, registry, ["stages.4.epochs=3"])
    with pytest.raises(ValueError, match="expected dotted.path=value"):
        apply_overrides({}, ["nothing"])


def test_deep_merge_replaces_lists() -> None:
    assert deep_merge({"a": {"b": 1, "c": [1, 2]}}, {"a": {"c": [3]}}) == {"a": {"b": 1, "c": [3]}}


def test_unparseable_and_missing_files(tmp_path: Path, registry) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(RecipeError, match="cannot parse"):
        load_recipe(bad, registry)
    with pytest.raises(RecipeError, match="file not found"):
        load_recipe(tmp_path / "none.toml", registry)
    (tmp_path / "r.yaml").write_text("name: x\n")
    with pytest.raises(RecipeError, match="unsupported recipe format"):
        load_recipe(tmp_path / "r.yaml", registry)


def test_schema_lists_the_kinds_of_each_slot(registry) -> None:
    text = json.dumps(recipe_schema(registry))
    for kind in ("toy_backbone", "toy_backbone_b", "toy_pretext", "toy_dataset"):
        assert f'"const": "{kind}"' in text


def test_recipe_without_either_pathway_is_refused_when_validated(registry) -> None:
    """The same check (letsmap.model_layout) as a model assembled in code gets, at validation."""
    data = toy_recipe()
    data["model"].pop("geometric")
    with pytest.raises(RecipeError, match=r"model: at least one of model\.geometric and model\.semantic is needed"):
        validate_recipe(data, registry)


def test_schedule_milestones_must_increase(registry) -> None:
    data = toy_recipe()
    data["stages"][0]["schedule"] = {"name": "multistep", "milestones": [2.0, 1.0], "factors": [0.1, 0.1]}
    with pytest.raises(RecipeError, match="milestones must increase"):
        validate_recipe(data, registry)
    data["stages"][0]["schedule"]["milestones"] = [1.0, 2.0]
    assert validate_recipe(data, registry).stages[0].schedule.milestones == [1.0, 2.0]


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        (("runtime", "deterministic"), "no", "runtime.deterministic: Input should be a valid boolean"),
        (("runtime", "deterministic"), 1, "runtime.deterministic: Input should be a valid boolean"),
        (("seed",), "7", "seed: Input should be a valid integer"),
        (("seed",), 7.0, "seed: Input should be a valid integer"),
        (("stages", 0, "optimizer", "lr"), float("inf"), "stages.0.optimizer.lr: inf is not a finite number"),
        (("stages", 0, "loss_weights"), {"toy_pretext": float("nan")}, "loss_weights.toy_pretext: nan is not"),
        (("name",), "../escape", "name: Value error, must be a slug"),
        (("name",), "runs/x", "name: Value error, must be a slug"),
        (("name",), "/tmp/x", "name: Value error, must be a slug"),
    ],
)
def test_recipes_validate_strictly_with_finite_numbers_and_a_slug_name(registry, path, value, message) -> None:
    data = toy_recipe()
    node = data
    for key in path[:-1]:
        node = node.setdefault(key, {}) if isinstance(node, dict) else node[key]
    node[path[-1]] = value
    with pytest.raises(RecipeError, match=re.escape(message)):
        validate_recipe(data, registry, "strict.toml")


def test_lists_are_tuples_and_ints_are_floats_under_strict_validation(registry) -> None:
    data = toy_recipe()
    data["stages"][0]["optimizer"] = {"lr": 1, "betas": [0.8, 0.9]}
    assert validate_recipe(data, registry).stages[0].optimizer.betas == (0.8, 0.9)


def test_deeply_nested_and_non_utf8_recipes_are_messages(tmp_path: Path, registry) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    toml_deep = tmp_path / "deep.toml"
    toml_deep.write_text("x = " + "[" * 100_000 + "]" * 100_000)
    for path, message in ((deep, "nested too deeply"), (toml_deep, "nested too deeply"), (latin, "not UTF-8")):
        with pytest.raises(RecipeError, match=message):
            load_recipe(path, registry)


def test_finetune_heads_and_best_metric_default_to_the_paper(registry) -> None:
    data = toy_recipe()
    data["stages"].append({"name": "finetune", "mode": "finetune", "pretext": [{"kind": "toy_pretext"}]})
    recipe = validate_recipe(data, registry)
    assert recipe.model.finetune_heads == ("bev",)
    assert [stage.best_metric for stage in recipe.stages] == ["val/pretext_loss", "miou"]
    data["model"]["heads"] = {}  # the default names a head only recipes with a BEV head have: not an error
    assert validate_recipe(data, registry).model.finetune_heads == ("bev",)


def test_an_unknown_finetune_head_or_best_metric_names_the_path_and_the_valid_values(registry) -> None:
    data = toy_recipe()
    data["model"]["finetune_heads"] = ["bevv"]
    data["stages"][0]["best_metric"] = "miou"  # a finetuning metric in a pretraining stage
    with pytest.raises(RecipeError) as info:
        validate_recipe(data, registry)
    message = str(info.value)
    assert "model.finetune_heads: unknown head 'bevv'; valid head names (model.heads): bev" in message
    assert "stages.0.best_metric: Value error, 'miou' is no pretrain metric; valid: val/pretext_loss" in message
