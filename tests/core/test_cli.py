"""The CLI through typer's CliRunner, on the toy registry."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest
import tomli_w
import torch
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands import context
from tests.core.recipe_fixtures import toy_plugins_loaded, toy_recipe

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

runner = CliRunner()


@pytest.fixture(autouse=True)
def toy_registry(monkeypatch):
    monkeypatch.setitem(context._state, "loaded", toy_plugins_loaded())
    monkeypatch.setattr(cli, "build_model", lambda model, registry: torch.nn.Identity())  # toy parts are no model


def write(path: Path, data: dict) -> Path:
    path.write_text(tomli_w.dumps(data))
    return path


def broken_recipe() -> dict:
    data = toy_recipe()
    data["model"]["backbone"]["kind"] = "toy_backbon"
    data["model"]["heads"]["bev"]["colour"] = "red"
    data["stages"][0]["batch_size"] = "twelve"
    return data


def test_validate_reports_every_error_of_every_file(tmp_path: Path) -> None:
    runnable = toy_recipe()
    runnable["stages"][0]["steps"] = 1  # validate checks what run checks: a stage needs a length
    good = write(tmp_path / "good.toml", runnable)
    bad = write(tmp_path / "bad.toml", broken_recipe())
    also_bad = write(tmp_path / "also_bad.toml", {**toy_recipe(), "nme": "typo"})
    result = runner.invoke(cli.app, ["recipe", "validate", str(good), str(bad), str(also_bad)])
    assert result.exit_code == 1
    out = result.output
    assert f"{good}: ok" in out
    assert f"{bad}: model.backbone.kind: unknown backbone kind 'toy_backbon'" in out
    assert re.search(r"valid kinds: [^;]*toy_backbone, toy_backbone_b", out)
    assert f"{bad}: model.heads.bev.colour: Extra inputs are not permitted" in out
    assert f"{bad}: stages.0.batch_size: Input should be a valid integer" in out
    assert f"{also_bad}: nme: Extra inputs are not permitted" in out
    assert "2 of 3 recipe(s) invalid" in out


def test_run_with_a_bad_recipe_writes_nothing(tmp_path: Path) -> None:
    bad = write(tmp_path / "bad.toml", broken_recipe())
    out_dir = tmp_path / "out"
    result = runner.invoke(cli.app, ["recipe", "run", str(bad), "--out", str(out_dir)])
    assert result.exit_code == 1
    assert "unknown backbone kind" in result.output
    assert not out_dir.exists()


def test_show_resolves_defaults_and_overrides(tmp_path: Path) -> None:
    path = write(tmp_path / "r.toml", toy_recipe())
    result = runner.invoke(cli.app, ["recipe", "show", str(path), "--format", "json", "--set", "seed=7"])
    assert result.exit_code == 0, result.output
    shown = json.loads(result.output)
    assert shown["seed"] == 7
    assert shown["stages"][0]["optimizer"] == {
        "name": "sgd", "lr": 0.005, "momentum": 0.9, "weight_decay": 1e-4, "betas": [0.9, 0.999]
    }  # fmt: skip
    as_toml = runner.invoke(cli.app, ["recipe", "show", str(path)])
    assert tomllib.loads(as_toml.output)["model"]["backbone"] == {"kind": "toy_backbone", "depth": 2}


def test_plugins_table_lists_slots_kinds_and_providers() -> None:
    result = runner.invoke(cli.app, ["plugins"])
    assert result.exit_code == 0
    for slot, kind in [("backbone", "toy_backbone"), ("pretext", "toy_pretext"), ("dataset", "toy_dataset")]:
        row = next(line for line in result.output.splitlines() if f" {kind} " in line)
        assert slot in row and "toy_plugins" in row
    rows = {kind: next(line for line in result.output.splitlines() if f" {kind} " in line) for kind in ("tmae", "rgb")}
    assert "pathways=('semantic',)" in rows["tmae"] and "head_role=rgb" in rows["rgb"]  # typed requires/provides


def test_schema_is_json_schema_of_the_recipe() -> None:
    result = runner.invoke(cli.app, ["schema"])
    assert result.exit_code == 0
    schema = json.loads(result.output)
    assert schema["title"] == "Recipe"
    assert {"name", "data", "model", "stages"} <= set(schema["required"])


def test_weights_convert_with_unknown_kind_or_bad_option_exits_1_without_traceback(tmp_path: Path) -> None:
    source = tmp_path / "any.pth"
    source.write_bytes(b"")
    target = str(tmp_path / "out.safetensors")
    unknown = runner.invoke(cli.app, ["weights", "convert", str(source), target, "--kind", "toy_backbon"])
    assert unknown.exit_code == 1, unknown.output
    assert "unknown backbone kind 'toy_backbon'" in unknown.output and "toy_backbone" in unknown.output
    malformed = runner.invoke(cli.app, ["weights", "convert", str(source), target, "--kind", "toy_backbone", "-o", "x"])
    assert malformed.exit_code == 1 and "expected dotted.path=value" in malformed.output


def test_infer_with_non_numeric_intrinsics_exits_1_naming_the_option(tmp_path: Path) -> None:
    command = ["infer", str(tmp_path / "a.png"), "--checkpoint", str(tmp_path / "c.safetensors")]
    result = runner.invoke(cli.app, [*command, "--out", str(tmp_path), "--intrinsics", "1,2,3,x"])
    assert result.exit_code == 1 and "--intrinsics: expected finite fx,fy,cx,cy" in result.output
