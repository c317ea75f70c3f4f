"""runtime.sync_batchnorm: BatchNorm statistics over both gloo processes equal one process's over the combined batch."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from torch import nn

from letsmap.engine.runner import run_recipe
from letsmap.engine.sync_batchnorm import GlobalBatchNorm, synchronise_batchnorm
from tests.engine import toy_engine
from tests.engine.engine_fixtures import final_weights, max_difference, toy_plugins, toy_recipe

BATCHNORM = ("stages.0.pretext.0.noise=0.0", "model.geometric.adapter.batchnorm=true")
STATISTICS = ("running_mean", "running_var")
TOLERANCE = 1e-5  # float32 sums in another order


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _join_group(rank: int, world_size: int, port: int) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world_size)
    )
    torch.set_num_threads(1)


def _layer() -> nn.BatchNorm2d:
    torch.manual_seed(0)
    layer = nn.BatchNorm2d(3, momentum=0.3)
    with torch.no_grad():
        layer.weight.uniform_(0.5, 1.5), layer.bias.uniform_(-0.5, 0.5)
    return layer


def _inputs() -> tuple[torch.Tensor, torch.Tensor]:
    """A batch of 4 with a different mean per sample (so half-batch statistics differ from whole-batch ones)."""
    generator = torch.Generator().manual_seed(1)
    x = torch.randn(4, 3, 5, 6, generator=generator) + torch.arange(4.0).view(4, 1, 1, 1)
    return x, torch.randn(4, 3, 5, 6, generator=generator)  # the input and the output's gradient


def _layer_worker(rank: int, world_size: int, port: int, out: str) -> None:
    """Each rank normalises its half of the batch through GlobalBatchNorm, forward and backward."""
    _join_group(rank, world_size, port)
    torch.distributed.init_process_group("gloo")
    layer = synchronise_batchnorm(_layer(), torch.device("cpu"))
    x, grad = (t.chunk(world_size)[rank] for t in _inputs())
    x.requires_grad_(True)
    y = layer(x)
    y.backward(grad)
    state = {"y": y.detach(), "x_grad": x.grad, **{k: v for k, v in layer.state_dict().items()}}
    state |= {"weight_grad": layer.weight.grad, "bias_grad": layer.bias.grad, "kind": type(layer).__name__}
    torch.save(state, Path(out) / f"rank{rank}.pt")
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_global_batchnorm_over_two_processes_equals_batchnorm_over_the_combined_batch(tmp_path: Path) -> None:
    mp.spawn(_layer_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    assert {rank["kind"] for rank in ranks} == {"GlobalBatchNorm"}

    layer = _layer()
    x, grad = _inputs()
    x.requires_grad_(True)
    y = layer(x)
    y.backward(grad)
    assert torch.allclose(torch.cat([r["y"] for r in ranks]), y, atol=1e-5)
    assert torch.allclose(torch.cat([r["x_grad"] for r in ranks]), x.grad, atol=1e-5)
    for name in STATISTICS:  # the same running statistics on both ranks, those of the whole batch
        assert all(torch.allclose(r[name], layer.state_dict()[name], atol=1e-6) for r in ranks)
    # each rank's parameter gradient is its half's share: DDP's average over ranks times 2 is the whole
    assert torch.allclose(ranks[0]["weight_grad"] + ranks[1]["weight_grad"], layer.weight.grad, atol=1e-5)
    assert torch.allclose(ranks[0]["bias_grad"] + ranks[1]["bias_grad"], layer.bias.grad, atol=1e-5)
    # the comparison is not vacuous: half a batch alone has other statistics
    alone = _layer()
    alone(_inputs()[0][:2])
    assert (alone.running_mean - layer.running_mean).abs().max() > 0.1


def test_global_batchnorm_in_one_process_or_in_eval_mode_is_batchnorm() -> None:
    reference, swapped = _layer(), synchronise_batchnorm(_layer(), torch.device("cpu"))
    assert isinstance(swapped, GlobalBatchNorm) and swapped.state_dict().keys() == reference.state_dict().keys()
    x, _ = _inputs()
    assert torch.equal(swapped(x), reference(x))
    assert all(torch.equal(swapped.state_dict()[k], reference.state_dict()[k]) for k in STATISTICS)
    swapped.eval(), reference.eval()
    assert torch.equal(swapped(x), reference(x))


def test_conversion_keeps_the_parameters_and_reaches_nested_layers() -> None:
    model = nn.Sequential(nn.Conv2d(3, 3, 1), nn.Sequential(_layer(), nn.ReLU()))
    weight = model[1][0].weight
    synchronise_batchnorm(model, torch.device("cpu"))
    assert isinstance(model[1][0], GlobalBatchNorm) and model[1][0].weight is weight


def _run_worker(rank: int, world_size: int, port: int, out: str, sync: bool) -> None:
    _join_group(rank, world_size, port)
    plugins = toy_plugins()
    recipe = toy_recipe(plugins, *BATCHNORM, f"runtime.sync_batchnorm={str(sync).lower()}")
    run_recipe(recipe, plugins, Path(out), builders=toy_engine.TOY_BUILDERS, show_progress=False)


def _losses(run: Path) -> list[float]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [row["loss"] for row in rows if row["stage"] == "pretrain" and "loss" in row and "event" not in row]


def _statistics(weights: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    found = {k: v for k, v in weights.items() if k.endswith(STATISTICS)}
    assert found  # the toy adapter's BatchNorm is there
    return found


@pytest.fixture(scope="module")
def one_process(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("single") / "run"
    plugins = toy_plugins()
    run_recipe(toy_recipe(plugins, *BATCHNORM), plugins, out, builders=toy_engine.TOY_BUILDERS, show_progress=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("sync", [True, False], ids=["synchronised", "per-process"])
def test_two_processes_train_batchnorm_like_one_process_only_when_synchronised(
    tmp_path: Path, one_process: Path, sync: bool
) -> None:
    ddp = tmp_path / "ddp"
    mp.spawn(_run_worker, args=(2, _free_port(), str(ddp), sync), nprocs=2, join=True)
    single_stats, ddp_stats = (_statistics(final_weights(run, "pretrain")) for run in (one_process, ddp))
    statistics_gap = max_difference(single_stats, ddp_stats)
    loss_gap = max(abs(a - b) for a, b in zip(_losses(one_process), _losses(ddp), strict=True))
    weights_gap = max_difference(final_weights(one_process, "pretrain"), final_weights(ddp, "pretrain"))
    if sync:
        assert statistics_gap <= TOLERANCE and loss_gap <= TOLERANCE and weights_gap <= TOLERANCE
    else:  # each process normalises by its own half batch: other statistics, other losses, other weights
        assert statistics_gap > 20 * TOLERANCE and weights_gap > 20 * TOLERANCE and loss_gap > 2 * TOLERANCE
