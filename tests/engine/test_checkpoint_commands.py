"""`letsmap eval` and `letsmap weights convert` given the checkpoints of a real tiny run."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from letsmap import cli
from letsmap.commands import context
from letsmap.engine.checkpoint import load_checkpoint, save_checkpoint
from tests.engine.engine_fixtures import TINY_REAL, tiny_real_run

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory, tiny_cache: Path) -> Path:
    out = tmp_path_factory.mktemp("checkpoints") / "run"
    with pytest.MonkeyPatch.context() as patch:  # the CLI state goes with the run (see conftest)
        patch.setattr(context, "_state", dict(context._state))
        result = runner.invoke(cli.app, tiny_real_run(tiny_cache, "--out", str(out)))
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_eval_refuses_the_miou_of_a_pretraining_checkpoint_unless_asked(
    tiny_run: Path, tiny_cache: Path, tmp_path: Path
) -> None:
    pretrained = tiny_run / "checkpoints" / "pretrain" / "final.safetensors"
    command = ["--no-plugins", "eval", str(TINY_REAL), f'--set=data.cache="{tiny_cache}"', f"--checkpoint={pretrained}"]
    refused = runner.invoke(cli.app, [*command, "--out", str(tmp_path / "refused")])
    assert refused.exit_code == 1, refused.output
    assert "BEV head was never trained" in refused.output and "--allow-untrained-head" in refused.output
    assert not (tmp_path / "refused").exists()
    allowed = runner.invoke(cli.app, [*command, "--out", str(tmp_path / "allowed"), "--allow-untrained-head"])
    assert allowed.exit_code == 0, allowed.output


@pytest.mark.slow
def test_eval_of_a_pretraining_stage_scores_its_masked_pretext_and_depth(
    tiny_run: Path, tiny_cache: Path, tmp_path: Path
) -> None:
    """The pretraining stage's T-MAE masks the image: the model is evaluated in that stage's mode."""
    pretrained = tiny_run / "checkpoints" / "pretrain" / "final.safetensors"
    command = ["--no-plugins", "eval", str(TINY_REAL), f'--set=data.cache="{tiny_cache}"', f"--checkpoint={pretrained}"]
    result = runner.invoke(cli.app, [*command, "--stage", "pretrain", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    table = (tmp_path / "eval_pretrain.md").read_text()
    assert "Val. pretext loss" in table and "prior: per-row median depth" in table


def test_weights_convert_takes_the_backbone_of_a_run_checkpoint(tiny_run: Path, tmp_path: Path) -> None:
    final = tiny_run / "checkpoints" / "finetune" / "final.safetensors"
    target = tmp_path / "backbone.safetensors"
    converted = runner.invoke(cli.app, ["--no-plugins", "weights", "convert", str(final), str(target)])
    assert converted.exit_code == 0, converted.output
    model, written = load_checkpoint(final).model, load_file(target)
    assert written and written.keys() == {k.removeprefix("backbone.") for k in model if k.startswith("backbone.")}
    assert all(torch.equal(tensor, model[f"backbone.{key}"]) for key, tensor in written.items())

    convert = ["--no-plugins", "weights", "convert", str(final), str(target)]
    other_kind = runner.invoke(cli.app, [*convert, "--kind", "dinov2"])
    assert other_kind.exit_code == 1 and "backbone is of kind 'resnet', not 'dinov2'" in other_kind.output
    assert other_kind.output.count("\n") <= 2  # one message, not a list of every key


def test_weights_convert_refuses_a_run_whose_semantic_pathway_has_an_encoder_of_its_own(
    tiny_run: Path, tmp_path: Path
) -> None:
    final = load_checkpoint(tiny_run / "checkpoints" / "finetune" / "final.safetensors")
    own = {**final.model, **{f"semantic.{k}": v for k, v in final.model.items() if k.startswith("backbone.")}}
    source = save_checkpoint(tmp_path / "own.safetensors", own, final.meta)
    target = tmp_path / "backbone.safetensors"
    result = runner.invoke(cli.app, ["--no-plugins", "weights", "convert", str(source), str(target)])
    assert result.exit_code == 1 and "an encoder of its own" in result.output and "not converted" in result.output
    assert not target.exists()
