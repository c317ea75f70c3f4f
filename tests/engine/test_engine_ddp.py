"""Two CPU processes (gloo) train the toy recipe like one process with the same global batch."""

from __future__ import annotations

import gc
import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from letsmap.engine.run_folder import RANK_CHECK, RunFolderError
from letsmap.engine.runner import run_recipe
from tests.engine import toy_engine
from tests.engine.engine_fixtures import final_weights, max_difference, toy_plugins, toy_recipe

DETERMINISTIC = ("stages.0.pretext.0.noise=0.0",)  # no per-rank randomness in the loss


def _worker(rank: int, world_size: int, port: int, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size)
    )
    torch.set_num_threads(1)
    plugins = toy_plugins()
    run_recipe(
        toy_recipe(plugins, *DETERMINISTIC), plugins, Path(out), builders=toy_engine.TOY_BUILDERS, show_progress=False
    )
    torch.save(toy_engine.BUILT[-1].state_dict(), Path(out) / f"rank{rank}.pt")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_gloo_ranks_match_each_other_and_one_process(tmp_path: Path) -> None:
    ddp = tmp_path / "ddp"
    mp.spawn(_worker, args=(2, _free_port(), str(ddp)), nprocs=2, join=True)
    rank0, rank1 = (torch.load(ddp / f"rank{r}.pt") for r in range(2))
    assert max_difference(rank0, rank1) == 0.0

    single = tmp_path / "single"
    plugins = toy_plugins()
    run_recipe(
        toy_recipe(plugins, *DETERMINISTIC), plugins, single, builders=toy_engine.TOY_BUILDERS, show_progress=False
    )
    assert max_difference(final_weights(single), rank0) <= 1e-5
    assert max_difference(final_weights(single), final_weights(ddp)) <= 1e-5
    # the weights did move, so the comparison is not between two untouched initialisations
    assert max_difference(final_weights(single, "pretrain"), final_weights(single)) > 1e-4
    # evaluation is all-reduced: every validation window counted once over both ranks
    ddp_eval, single_eval = (json.loads((run / "eval" / "finetune.json").read_text()) for run in (ddp, single))
    assert single_eval and ddp_eval.keys() == single_eval.keys()  # the loop below is not vacuous
    for row, metrics in single_eval.items():
        assert ddp_eval[row].keys() == metrics.keys()
        assert all(abs(ddp_eval[row][k] - v) <= 1e-6 for k, v in metrics.items())


def _unshared_worker(rank: int, world_size: int, port: int, root: str) -> None:
    """Rank 1 sees another folder at the same --out, as a node without the shared filesystem would."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size)
    )
    torch.set_num_threads(1)
    plugins = toy_plugins()
    out = Path(root) / f"node{rank}" / "run"
    try:
        run_recipe(toy_recipe(plugins), plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False)
    except RunFolderError as error:
        (Path(root) / f"rank{rank}.txt").write_text(str(error))


@pytest.mark.slow
def test_a_run_folder_that_not_every_rank_sees_is_refused_before_training(tmp_path: Path) -> None:
    mp.spawn(_unshared_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    messages = [(tmp_path / f"rank{r}.txt").read_text() for r in range(2)]
    assert all("not visible to every process" in m and "every node mounts" in m for m in messages)
    run = tmp_path / "node0" / "run"
    assert not (run / "checkpoints").exists() and not (run / RANK_CHECK).exists()  # nothing trained, check removed


def _rank0_disk_full_worker(rank: int, world_size: int, port: int, root: str) -> None:
    """Rank 0's checkpoint write fails (a full disk) while rank 1 goes on to its next collective."""
    import datetime

    from letsmap.engine import stage_loop
    from letsmap.engine.checkpoint import CheckpointError

    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size)
    )
    torch.set_num_threads(1)
    # a short collective timeout: were rank 1 left waiting, it would fail with a timeout, not with rank 0's news
    torch.distributed.init_process_group("gloo", timeout=datetime.timedelta(seconds=60))
    if rank == 0:

        def full_disk(path: Path, *args: object) -> None:
            raise CheckpointError(f"{path}: no space left on the device")

        stage_loop.save_checkpoint = full_disk  # type: ignore[assignment]
    plugins = toy_plugins()
    try:
        out = Path(root) / "run"
        run_recipe(toy_recipe(plugins), plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False)
    except Exception as error:  # noqa: BLE001 - the test reads what each rank stopped with
        (Path(root) / f"rank{rank}.txt").write_text(f"{type(error).__name__}: {error}")
    finally:
        # the failed run's DDP wrapper (kept by the toy builders and by cycles) must go before its group: freed
        # at exit after the group, its reducer aborted the process now and then (SIGABRT, "terminate called")
        toy_engine.BUILT.clear()
        gc.collect()
        torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_a_failure_in_rank_0s_own_work_stops_every_rank_with_its_news(tmp_path: Path) -> None:
    mp.spawn(_rank0_disk_full_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    rank0, rank1 = ((tmp_path / f"rank{r}.txt").read_text() for r in range(2))
    assert rank0.startswith("CheckpointError:") and "no space left" in rank0
    assert rank1.startswith("OtherRankFailed: rank 1: rank 0 failed"), rank1
