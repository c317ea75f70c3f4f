"""Every paper recipe builds its model and its data source at tiny scale and runs one forward.

The recipe is shrunk by ``tiny_scale.tiny_overrides`` only; then one training window of its dataset is
read from a fixture tree in the real layout, the model predicts a BEV map, and every pretext task of every
stage computes its loss on that window (photometric + T-MAE for pretraining, BEV cross-entropy for
finetuning). One chain also runs for real through the CLI: the header commands of the KITTI-360 pretraining
and finetuning, one step each.
"""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from letsmap.cli import app
from letsmap.data.batch import collate
from letsmap.model import build_model, build_pretexts
from letsmap.parts import run_pretexts
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_raw, load_recipe
from letsmap.registry import Registry
from tests.recipes.recipe_files import PAPER, REPO, label, recipe_files
from tests.recipes.tiny_scale import FixtureRoots, one_step_overrides, tiny_overrides, write_fixture_trees

PAPER_RECIPES = recipe_files(PAPER)


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


@pytest.fixture(scope="module")
def roots(tmp_path_factory: pytest.TempPathFactory) -> FixtureRoots:
    return write_fixture_trees(tmp_path_factory.mktemp("paper-data"))


@pytest.mark.parametrize("path", PAPER_RECIPES, ids=label)
def test_paper_recipe_runs_one_forward_at_tiny_scale(path: Path, registry: Registry, roots: FixtureRoots) -> None:
    recipe = load_recipe(path, registry, tiny_overrides(load_raw(path), roots)).recipe
    model = build_model(recipe.model, registry)
    source = registry.build("dataset", recipe.data)
    window = source.labelled_ids("train")[0]
    batch = collate([source.window(window)])
    cameras, timesteps = len(recipe.data.cameras), len(recipe.data.timesteps)
    assert batch.images.shape[:3] == (1, timesteps, cameras)

    with torch.no_grad():
        logits = model.predict_bev(batch).logits
    head = recipe.model.heads["bev"]
    grid = model.grid
    assert logits.shape == (1, head.classes, grid.nz * head.upsample, grid.nx * head.upsample)
    assert torch.isfinite(logits).all()

    for stage in recipe.stages:
        model.set_mode(stage.mode)
        for pretext in build_pretexts(stage.pretext, registry):
            loss = run_pretexts(model, [pretext], batch)[0].loss
            assert loss.ndim == 0 and torch.isfinite(loss), f"{stage.name}/{pretext.kind}: loss {loss}"
            assert loss.requires_grad, f"{stage.name}/{pretext.kind}: the loss reaches no trainable weight"


def test_a_missing_dinov2_checkpoint_passes_validation_and_stops_the_build(registry: Registry) -> None:
    """The weights path is only a path in the recipe; building the backbone names the missing file."""
    path = PAPER / "kitti360" / "pretrain.toml"
    recipe = load_recipe(path, registry, ['model.backbone.variant="tiny"']).recipe
    assert str(recipe.model.backbone.weights) == "checkpoints/dinov2_vitb14_pretrain.pth"
    with pytest.raises(FileNotFoundError, match="checkpoints/dinov2_vitb14_pretrain.pth"):
        build_model(recipe.model, registry)


@pytest.mark.slow
def test_header_commands_chain_pretraining_into_finetuning(
    roots: FixtureRoots, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Run the header commands of kitti360/pretrain.toml then finetune.toml (one step each, tiny): the
    finetuning's literal ``init_from`` finds the checkpoint the pretraining wrote under its default out."""
    monkeypatch.chdir(tmp_path)  # the recipes' relative paths (runs/, checkpoints/) resolve here
    for name in ("pretrain.toml", "finetune.toml"):
        path = PAPER / "kitti360" / name
        words = shlex.split(path.read_text(encoding="utf-8").splitlines()[0].removeprefix("# "))
        assert words[:3] == ["letsmap", "recipe", "run"] and (REPO / words[3]) == path
        raw = load_raw(path)
        sets = tiny_overrides(raw, roots) + one_step_overrides(raw)
        result = CliRunner().invoke(app, [*words[1:3], str(path), *words[4:], *(f"--set={s}" for s in sets)])
        assert result.exit_code == 0, result.output
    log = (tmp_path / "runs" / "kitti360-finetune" / "metrics.jsonl").read_text()
    assert "runs/kitti360-pretrain/checkpoints/pretrain/final.safetensors" in log


def test_a_label_raster_that_does_not_cover_the_grid_stops_the_run_naming_both_extents(
    roots: FixtureRoots, tmp_path: Path
) -> None:
    """1 m labels cropped to 4 x 4 px cover +-2 m, 0-4 m; the tiny grid covers +-4 m, 0-8 m: one message, exit 1."""
    path = PAPER / "kitti360" / "no_pretraining.toml"
    raw = load_raw(path)
    sets = [*tiny_overrides(raw, roots), *one_step_overrides(raw), "data.bev={ resolution = 1.0, crop = [4, 4] }"]
    result = CliRunner().invoke(app, ["recipe", "run", str(path), *(f"--set={s}" for s in sets),
                                      "--out", str(tmp_path / "run")])
    assert result.exit_code == 1
    assert "the BEV labels cover x -2.000..2.000 m, z 0.000..4.000 m (4 x 4 px of 1 m" in result.output
    assert "model.voxel_grid covers x -4.000..4.000 m, z 0.000..8.000 m (4 x 4 voxels of 2 m)" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "run" / "checkpoints").exists()
