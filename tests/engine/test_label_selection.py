"""``letsmap labels select`` through the CLI on the tiny synthetic world: no label read, the split a finetuning stage
with ``labels.mode = "file"`` trains on exactly, and one message (exit 1, no traceback) for each input it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from letsmap import cli
from letsmap.builtins.datasets import kitti360
from letsmap.data.splits import LabelSplit
from letsmap.engine import runner
from letsmap.engine.checkpoint import save_checkpoint
from letsmap.model import build_model
from letsmap.plugin_manager import load_plugins
from letsmap.recipe import load_recipe
from tests.engine.engine_fixtures import TINY_REAL

FRAMES = "data.world.frames=8"  # 7 training windows of 2 timesteps in the one training town


def world(cache: Path) -> list[str]:
    return [f'--set=data.cache="{cache}"', f"--set={FRAMES}"]


def select(cache: Path, out: Path, *options: str, recipe: Path = TINY_REAL) -> tuple[int, str]:
    result = CliRunner().invoke(cli.app, ["--no-plugins", "labels", "select", str(recipe), *world(cache),
                                          "--out", str(out), *options])  # fmt: skip
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    return result.exit_code, result.output


def untrained_checkpoint(path: Path, *overrides: str) -> Path:
    """The tiny recipe's model (with ``overrides``) saved with its recipe, as a pretraining run would write it."""
    registry = load_plugins(autoload=False).registry
    recipe = load_recipe(TINY_REAL, registry, [FRAMES, *overrides]).recipe
    meta = {"recipe": recipe.model_dump(mode="json"), "stage": "pretrain", "stage_index": 0}
    return save_checkpoint(path, build_model(recipe.model, registry).state_dict(), meta)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return untrained_checkpoint(tmp_path_factory.mktemp("pretrained") / "final.safetensors")


def refuse_labels(*args: object, **kwargs: object) -> None:
    raise AssertionError("a label was read")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["random", "spread", "k_center"])
def test_selection_reads_no_label_and_is_the_same_for_a_seed(
    kind: str, tiny_cache: Path, checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    select(tiny_cache, tmp_path / "warm.json", "--budget", "1", "--strategy", "random")  # the world generated first
    for name in ("read_bev_label", "read_front_label", "read_visibility"):
        monkeypatch.setattr(kitti360, name, refuse_labels)
    for name in ("labelled_ids", "labelled_frames", "_bev", "_fv"):
        monkeypatch.setattr(kitti360.Kitti360Source, name, refuse_labels)
    options = ["--budget", "3", "--strategy", kind, "--checkpoint", str(checkpoint), "--seed", "4"]
    splits = []
    for name in ("first.json", "again.json"):
        code, output = select(tiny_cache, tmp_path / name, *options)
        assert code == 0, output
        splits.append(LabelSplit.from_json((tmp_path / name).read_text(encoding="utf-8")))
    assert splits[0] == splits[1] and len(splits[0].ids) == 3
    assert (splits[0].method, splits[0].strategy, splits[0].seed, splits[0].pool_size) == ("selected", kind, 4, 7)


@pytest.mark.slow
def test_a_finetuning_stage_with_mode_file_trains_on_exactly_the_split(
    tiny_cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    split = tmp_path / "split.json"
    assert select(tiny_cache, split, "--budget", "30%", "--strategy", "spread")[0] == 0
    finetune_only = tmp_path / "finetune.toml"
    finetune_only.write_text(
        f'extends = {json.dumps(str(TINY_REAL))}\nunset = ["stages.pretrain", "stages.finetune.init_from"]\n'
        f'[[stages]]\nname = "finetune"\nlabels = {{ mode = "file", path = {json.dumps(str(split))} }}\n',
        encoding="utf-8",
    )
    trained: list[list[str]] = []
    original = runner.train_batches

    def recorded(source, ids, *args, **kwargs):  # noqa: ANN001, ANN202 (runner.train_batches' own arguments)
        trained.append(list(ids))
        return original(source, ids, *args, **kwargs)

    monkeypatch.setattr(runner, "train_batches", recorded)
    result = CliRunner().invoke(cli.app, ["--no-plugins", "recipe", "run", str(finetune_only), *world(tiny_cache),
                                          "--out", str(tmp_path / "run")])  # fmt: skip
    assert result.exit_code == 0, result.output
    chosen = LabelSplit.from_json(split.read_text(encoding="utf-8"))
    assert len(chosen.ids) == 3 and trained == [list(chosen.ids)]
    assert LabelSplit.from_json((tmp_path / "run" / "labels" / "finetune.json").read_text()) == chosen


def test_a_budget_larger_than_the_pool_is_one_message(tiny_cache: Path, tmp_path: Path) -> None:
    code, output = select(tiny_cache, tmp_path / "split.json", "--budget", "8", "--strategy", "random")
    assert code == 1 and "--budget '8': 8 windows is more than the 7 training windows" in output
    assert not (tmp_path / "split.json").exists()


def test_an_empty_pool_is_one_message(tiny_cache: Path, tmp_path: Path) -> None:
    code, output = select(tiny_cache, tmp_path / "split.json", "--budget", "1%", "--strategy", "spread",
                          "--set=data.timesteps=[0, 8]")  # fmt: skip  (no window of 8 frames spans 9)
    assert code == 1 and "stage 'finetune': split 'train' has no training windows to choose from" in output


@pytest.mark.slow
def test_a_checkpoint_of_another_recipe_is_one_message(tiny_cache: Path, tmp_path: Path) -> None:
    other = untrained_checkpoint(tmp_path / "other.safetensors", "model.semantic.adapter.width=24")
    code, output = select(tiny_cache, tmp_path / "split.json", "--budget", "2", "--strategy", "k_center",
                          "--checkpoint", str(other))  # fmt: skip
    assert code == 1 and "other.safetensors" in output and "another recipe" in output, output


def test_a_feature_strategy_without_a_checkpoint_or_an_unknown_strategy_is_one_message(
    tiny_cache: Path, tmp_path: Path
) -> None:
    code, output = select(tiny_cache, tmp_path / "split.json", "--budget", "2", "--strategy", "k_center")
    assert code == 1 and "--strategy k_center reads the semantic pathway's features: pass --checkpoint" in output
    code, output = select(tiny_cache, tmp_path / "split.json", "--budget", "2", "--strategy", "sprad")
    assert code == 1 and "unknown label_strategy kind 'sprad'" in output and "did you mean 'spread'" in output
    geometric = ("--budget", "2", "--strategy", "k_center", "-o", "pathway=geometric")
    code, output = select(tiny_cache, tmp_path / "split.json", *geometric)  # the option reaches the strategy
    assert code == 1 and "--strategy k_center reads the geometric pathway's features" in output
    code, output = select(tiny_cache, tmp_path / "split.json", "--budget", "2", "--strategy", "k_center", "-o",
                          "pathway=sideways")  # fmt: skip
    assert code == 1 and "--option for strategy 'k_center'" in output and "Traceback" not in output
