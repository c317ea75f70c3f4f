"""stages.N.accumulate: k micro-batches of batch b train like one step of batch k x b, in one process and in two."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from letsmap.engine.batches import EpochOrder
from letsmap.engine.preflight import data_problems
from letsmap.engine.runner import run_recipe
from tests.engine import toy_engine
from tests.engine.engine_fixtures import final_weights, max_difference, toy_plugins, toy_recipe

DETERMINISTIC = ("stages.0.pretext.0.noise=0.0",)  # no randomness in the loss: the split is all that differs
HALVES = tuple(f"stages.{i}.{key}={value}" for i in (0, 1) for key, value in (("batch_size", 2), ("accumulate", 2)))
TOLERANCE = 1e-5  # float32 sums in another order


def _run(out: Path, *overrides: str) -> Path:
    plugins = toy_plugins()
    recipe = toy_recipe(plugins, *DETERMINISTIC, *overrides)
    run_recipe(recipe, plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False)
    return out


@pytest.fixture(scope="module")
def whole_batches(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The toy recipe as it is: batches of 4."""
    return _run(tmp_path_factory.mktemp("whole") / "run")


def test_micro_batches_of_a_step_hold_the_windows_of_one_whole_batch() -> None:
    whole = EpochOrder(16, 4, 1, 0, seed=5)
    micro = EpochOrder(16, 2, 1, 0, seed=5, accumulate=2)
    assert micro.steps_per_epoch == whole.steps_per_epoch == 4
    pairs = micro.rank_batches(0)
    assert [len(b) for b in pairs] == [2] * 8
    assert [sorted(pairs[2 * i] + pairs[2 * i + 1]) for i in range(4)] == [sorted(b) for b in whole.rank_batches(0)]
    # two ranks of batch 2: each takes its own micro-batch of 1 per part, together the step's four windows
    ranks = [EpochOrder(16, 2, 2, r, seed=5, accumulate=2).rank_batches(0, skip=1) for r in range(2)]
    assert sorted(sum(ranks[0][:2] + ranks[1][:2], [])) == sorted(whole.rank_batches(0, skip=1)[0])
    with pytest.raises(ValueError, match="fewer than one optimiser step's 4 x 5"):
        EpochOrder(16, 4, 1, 0, seed=5, accumulate=5)


@pytest.mark.slow
def test_two_micro_batches_of_2_train_like_one_batch_of_4(tmp_path: Path, whole_batches: Path) -> None:
    halves = _run(tmp_path / "halves", *HALVES)
    assert max_difference(final_weights(halves), final_weights(whole_batches)) <= TOLERANCE
    # the weights did move, so the comparison is not between two untouched initialisations
    assert max_difference(final_weights(whole_batches, "pretrain"), final_weights(whole_batches)) > 1e-4
    # and without accumulation, batches of 2 train otherwise
    plain = _run(tmp_path / "plain", "stages.0.batch_size=2", "stages.0.steps=12")
    assert max_difference(final_weights(plain, "pretrain"), final_weights(whole_batches, "pretrain")) > 1e-3


def _worker(rank: int, world_size: int, port: int, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size)
    )
    torch.set_num_threads(1)
    _run(Path(out), *HALVES)


@pytest.mark.slow
def test_two_processes_accumulating_micro_batches_of_1_train_like_one_process(
    tmp_path: Path, whole_batches: Path
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ddp = tmp_path / "ddp"
    mp.spawn(_worker, args=(2, port, str(ddp)), nprocs=2, join=True)  # DDP's no_sync on the first micro-batch
    assert max_difference(final_weights(ddp), final_weights(whole_batches)) <= TOLERANCE


def test_a_stage_needs_batch_size_x_accumulate_windows() -> None:
    plugins = toy_plugins()
    recipe = toy_recipe(plugins, "stages.1.batch_size=4", "stages.1.accumulate=3")  # 8 labelled windows
    source = plugins.registry.build("dataset", recipe.data)
    assert data_problems(recipe, source, plugins.registry) == [
        "stages.1 ('finetune').batch_size: 4 x accumulate 3 is more than the 8 labelled training windows: lower it "
        "or label more"
    ]
