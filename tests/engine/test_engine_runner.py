"""The stage runner on the toy model path: output layout, exact resume, failure behaviour."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from letsmap.engine.checkpoint import load_checkpoint
from letsmap.engine.preflight import check_label_extent
from letsmap.engine.priors import CONSTANT_DEPTH, MAJORITY_CLASS, ROW_DEPTH
from letsmap.engine.run_folder import RunFolderError
from letsmap.engine.runner import RecipeRunError, RunControls, run_recipe
from letsmap.engine.stage_loop import RunInterrupted, TrainingDiverged, selection_score
from letsmap.geometry.bev import BevSpec
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.recipe import validate_recipe
from tests.engine import toy_engine
from tests.engine.engine_fixtures import final_weights, max_difference, toy_plugins, toy_recipe


def run(out: Path, *overrides: str, **options) -> dict:
    plugins = toy_plugins()
    return run_recipe(
        toy_recipe(plugins, *overrides), plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False, **options
    )


def test_two_stage_run_writes_the_documented_layout(tmp_path: Path) -> None:
    out = tmp_path / "run"
    results = run(out)
    assert set(results) == {"pretrain", "finetune"}
    assert 0.0 <= results["finetune"]["miou"] <= 1.0 and "depth/abs_rel" in results["pretrain"]
    assert json.loads((out / "recipe.json").read_text())["name"] == "toy-engine"
    labels = json.loads((out / "labels" / "finetune.json").read_text())
    assert len(labels["ids"]) == 8 and labels["pool_size"] == 16  # fraction 0.5 of 16 labelled windows
    for stage in ("pretrain", "finetune"):
        assert (out / "checkpoints" / stage / "final.safetensors").is_file()
        assert (out / "eval" / f"{stage}.md").is_file() and (out / "eval" / f"{stage}.json").is_file()
    assert "| Road | Side. | Build. |" in (out / "eval" / "finetune.md").read_text()
    pictures = {p.name for p in (out / "pictures" / "finetune").rglob("*.png")}
    assert {"0_input.png", "0_bev_prediction.png", "0_bev_truth.png", "0_improvement.png", "0_depth.png"} <= pictures
    assert {"0_masked_input.png", "0_reconstruction.png"} <= {p.name for p in (out / "pictures").rglob("*.png")}
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert any(r.get("event") == "eval" and "miou" in r for r in records)
    steps = [r for r in records if "loss" in r and "event" not in r]
    assert steps and all({"loss", "lr", "samples_per_s"} <= r.keys() for r in steps)
    meta = load_checkpoint(out / "checkpoints" / "finetune" / "final.safetensors").meta
    assert meta["recipe"]["name"] == "toy-engine" and meta["git_revision"] and "dataset:toy_windows" in meta["plugins"]
    # the finetune stage started from the pretrained weights: the frozen backbone is the pretrained one
    pre, fine = final_weights(out, "pretrain"), final_weights(out, "finetune")
    assert max_difference({"w": pre["backbone.weight"]}, {"w": fine["backbone.weight"]}) == 0.0


@pytest.mark.slow
def test_interrupted_and_resumed_equals_uninterrupted(tmp_path: Path) -> None:
    straight = tmp_path / "straight"
    run(straight, "stages.0.checkpoint_every=2")

    stopped = tmp_path / "stopped"
    controls = RunControls()

    def stop_at_step_3(stage: str, done: int) -> None:
        if stage == "pretrain" and done == 3:
            controls.stop.set()  # what Ctrl-C does

    controls.on_step = stop_at_step_3
    with pytest.raises(RunInterrupted, match="after step 3") as info:
        run(stopped, "stages.0.checkpoint_every=2", controls=controls)
    assert info.value.checkpoint.name == "step_00000003.safetensors"
    assert not (stopped / "checkpoints" / "pretrain" / "final.safetensors").exists()
    with pytest.raises(RunFolderError, match="--resume"):
        run(stopped, "stages.0.checkpoint_every=2")
    run(stopped, "stages.0.checkpoint_every=2", resume=True)
    assert max_difference(final_weights(straight), final_weights(stopped)) <= 1e-6
    assert max_difference(final_weights(straight, "pretrain"), final_weights(stopped, "pretrain")) <= 1e-6


@pytest.mark.slow
def test_resumed_stage_keeps_its_evaluation_table_and_best_checkpoint(tmp_path: Path) -> None:
    options = ("stages.0.checkpoint_every=2", "stages.0.eval_every=2", "stages.0.steps=10")
    straight = tmp_path / "straight"
    run(straight, *options)
    stopped = tmp_path / "stopped"
    controls = RunControls()
    controls.on_step = lambda stage, done: controls.stop.set() if (stage, done) == ("pretrain", 5) else None
    with pytest.raises(RunInterrupted, match="after step 5"):
        run(stopped, *options, controls=controls)
    run(stopped, *options, resume=True)
    tables = [json.loads((out / "eval" / "pretrain.json").read_text()) for out in (straight, stopped)]
    steps = {f"pretrain @ step {n}" for n in (2, 4, 6, 8, 10)}
    assert tables[0].keys() == tables[1].keys() == steps | {CONSTANT_DEPTH, ROW_DEPTH}
    rows = [line for line in (stopped / "eval" / "pretrain.md").read_text().splitlines() if "@ step" in line]
    assert [row.split(" | ")[0] for row in rows] == [f"| pretrain @ step {n}" for n in (2, 4, 6, 8, 10)]
    best = [load_checkpoint(out / "checkpoints" / "pretrain" / "best.safetensors").meta for out in (straight, stopped)]
    assert best[0]["step"] == best[1]["step"] and best[0]["best_score"] == best[1]["best_score"]


def test_tables_show_the_priors_beside_the_model_and_depth_within_the_field_range(tmp_path: Path) -> None:
    out = tmp_path / "run"
    run(out)
    finetune = json.loads((out / "eval" / "finetune.json").read_text())
    assert {CONSTANT_DEPTH, ROW_DEPTH, MAJORITY_CLASS} <= finetune.keys()
    assert 0.0 <= finetune[MAJORITY_CLASS]["miou"] <= 1.0 and "depth/abs_rel" not in finetune[MAJORITY_CLASS]
    model = finetune["finetune @ step 4"]
    assert (model["depth/near"], model["depth/far"]) == (2.0, 8.0)  # the toy field's range
    assert finetune[CONSTANT_DEPTH]["depth/far"] == 8.0
    text = (out / "eval" / "finetune.md").read_text()
    assert "| prior: per-cell majority class |" in text and "Depth over truth within [2, 8] m" in text
    assert "the BEV prior on 8 labelled training windows" in text  # the finetuning stage's chosen labels
    pretrain = (out / "eval" / "pretrain.md").read_text()
    assert "| prior: constant median depth |" in pretrain and "Road" not in pretrain  # no BEV truth scored


def test_pretraining_picks_best_by_validation_pretext_loss_never_by_depth(tmp_path: Path) -> None:
    assert selection_score("val/pretext_loss", {"depth/abs_rel": 0.1}) is None
    assert selection_score("val/pretext_loss", {"depth/abs_rel": 0.1, "val/pretext_loss": 2.0}) == -2.0
    assert selection_score("miou", {"miou": 0.3, "val/pretext_loss": 2.0}) == 0.3
    assert selection_score("iou/car", {"miou": 0.3, "iou/car": 0.5}) == 0.5
    out = tmp_path / "run"
    run(out, "stages.0.eval_every=2", "stages.0.checkpoint_every=2", "stages.0.steps=10")
    rows = json.loads((out / "eval" / "pretrain.json").read_text())
    losses = {
        int(label.rsplit(" ", 1)[-1]): row["val/pretext_loss"] for label, row in rows.items() if "@ step" in label
    }
    assert sorted(losses) == [2, 4, 6, 8, 10]
    best = load_checkpoint(out / "checkpoints" / "pretrain" / "best.safetensors").meta
    assert best["step"] == min(losses, key=losses.get) and best["best_score"] == -min(losses.values())


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    out = tmp_path / "nan"
    with pytest.raises(TrainingDiverged, match=r"stage 'pretrain', step 5: the loss is not finite.*step_00000004"):
        run(out, "stages.0.checkpoint_every=2", "stages.0.pretext.0.nan_after=4")
    folder = out / "checkpoints" / "pretrain"
    assert sorted(p.name for p in folder.glob("step_*")) == ["step_00000002.safetensors", "step_00000004.safetensors"]
    good = load_checkpoint(folder / "step_00000004.safetensors")
    assert all(v.isfinite().all() for v in good.model.values())


def test_weights_an_update_made_non_finite_are_neither_evaluated_nor_saved(tmp_path: Path) -> None:
    built: list[torch.nn.Module] = []

    def build_model(model: object, registry: object) -> torch.nn.Module:
        built.append(toy_engine.build_toy_model(model, registry))
        return built[-1]

    def break_weights(stage: str, done: int) -> None:
        if done == 3:
            built[-1].backbone.weight.data.fill_(float("inf"))  # what an overflowing update leaves

    out = tmp_path / "run"
    plugins = toy_plugins()
    builders = toy_engine.ModelBuilders(build_model=build_model, build_pretexts=toy_engine.build_toy_pretexts)
    recipe = toy_recipe(plugins, "stages.0.checkpoint_every=2", "stages.0.eval_every=3")
    with pytest.raises(TrainingDiverged, match=r"stage 'pretrain', step 3: the update made 1 weight tensors not finite "
                       r"\(backbone.weight, ...\); the last good checkpoint is .*step_00000002"):  # fmt: skip
        run_recipe(recipe, plugins, out, builders=builders, controls=RunControls(on_step=break_weights),
                   show_progress=False)  # fmt: skip
    assert [p.name for p in (out / "checkpoints" / "pretrain").glob("*.safetensors")] == ["step_00000002.safetensors"]


def test_recipe_problems_write_nothing_and_existing_folders_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(RecipeRunError, match="init_from: 'finetune' must be an earlier stage"):
        run(out, "stages.0.init_from='finetune'")
    with pytest.raises(RecipeRunError, match="loss_weights names 'nope'"):
        run(out, "stages.0.loss_weights={nope = 1.0}")
    assert not out.exists()
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    with pytest.raises(RunFolderError, match="exists"):
        run(out)
    with pytest.raises(RunFolderError, match="not a LetsMap run folder"):
        run(out, overwrite=True)
    assert (out / "precious.txt").read_text() == "keep me"


def test_init_from_a_checkpoint_takes_only_the_named_keys(tmp_path: Path) -> None:
    donor_run = tmp_path / "donor"
    run(donor_run)
    donor = final_weights(donor_run, "pretrain")
    data = toy_engine.toy_recipe()
    data["stages"] = [data["stages"][1] | {"init_from": str(donor_run / "checkpoints/pretrain/final.safetensors")}]
    data["stages"][0]["init_keys"] = ["geometric.adapter"]
    plugins = toy_plugins()
    out = tmp_path / "partial"
    run_recipe(
        validate_recipe(data, plugins.registry), plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False
    )
    mine = final_weights(out)
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["keys"] for r in records if r.get("event") == "init_from"] == [2]  # adapter weight and bias
    assert torch.equal(mine["geometric.adapter.weight"], donor["geometric.adapter.weight"])  # taken, then frozen
    assert not torch.equal(mine["geometric.field.weight"], donor["geometric.field.weight"])  # not taken


def test_offline_evaluation_refuses_a_checkpoint_that_lacks_part_of_the_model(tmp_path: Path) -> None:
    from letsmap.engine.checkpoint import CheckpointError
    from letsmap.engine.offline import evaluate_checkpoint

    out = tmp_path / "run"
    run(out)
    final = out / "checkpoints" / "finetune" / "final.safetensors"
    plugins = toy_plugins()
    rows = evaluate_checkpoint(toy_recipe(plugins), final, plugins, tmp_path / "eval", builders=toy_engine.TOY_BUILDERS)
    assert list(rows)[1:] == [CONSTANT_DEPTH, ROW_DEPTH, MAJORITY_CLASS]  # the checkpoint's row, then the priors
    assert 0.0 <= rows["toy-engine (final.safetensors)"]["miou"] <= 1.0
    assert "| prior: per-row median depth |" in (tmp_path / "eval" / "eval_finetune.md").read_text()
    other = toy_recipe(plugins, 'model.heads.extra={kind = "toy_head"}')  # a head the run never trained
    with pytest.raises(CheckpointError, match=r"lacks \d+ weights .*heads\.extra"):
        evaluate_checkpoint(other, final, plugins, tmp_path / "eval", builders=toy_engine.TOY_BUILDERS)


def test_label_extent_check_passes_within_half_a_label_pixel_and_names_both_extents_otherwise() -> None:
    class Labelled:
        def __init__(self, spec: BevSpec | None) -> None:
            self.spec = spec

        def bev_extent(self) -> BevSpec | None:
            return self.spec

    skyeye_grid = VoxelGridSpec(voxel_size=0.595, nx=96, ny=34, nz=88, x_min=-28.56, y_min=-17.0, z_min=0.0)
    check_label_extent(Labelled(BevSpec.kitti360_skyeye()), skyeye_grid)  # 57.14 x 52.38 m vs 57.12 x 52.36 m
    check_label_extent(Labelled(None), skyeye_grid)  # no labels: nothing to check
    small = VoxelGridSpec(voxel_size=1.0, nx=32, ny=8, nz=32, x_min=-16.0, y_min=-5.0, z_min=0.0)
    with pytest.raises(RecipeRunError) as caught:
        check_label_extent(Labelled(BevSpec.kitti360_skyeye()), small)
    message = str(caught.value)
    assert "x -28.570..28.570 m, z 0.000..52.378 m (768 x 704 px of 0.0744 m" in message
    assert "x -16.000..16.000 m, z 0.000..32.000 m (32 x 32 voxels of 1 m)" in message


def test_offline_evaluation_refuses_non_finite_metrics_and_writes_no_table(tmp_path: Path) -> None:
    from letsmap.engine.checkpoint import CheckpointError, save_checkpoint
    from letsmap.engine.offline import evaluate_checkpoint

    out = tmp_path / "run"
    run(out)
    final = load_checkpoint(out / "checkpoints" / "finetune" / "final.safetensors")
    poisoned = {key: torch.full_like(value, float("nan")) for key, value in final.model.items()}
    meta = {key: value for key, value in final.meta.items() if key not in ("format", "sha256", "optimizer")}
    nan_path = save_checkpoint(tmp_path / "nan" / "final.safetensors", poisoned, meta)
    plugins = toy_plugins()
    with pytest.raises(CheckpointError, match=r"nan.*final.safetensors: evaluation gave non-finite"):
        evaluate_checkpoint(toy_recipe(plugins), nan_path, plugins, tmp_path / "eval", builders=toy_engine.TOY_BUILDERS)
    assert not (tmp_path / "eval").exists()
