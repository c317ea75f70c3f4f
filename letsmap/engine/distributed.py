"""Process group set-up for torchrun / DDP, rank helpers and all-reduce.

A run is distributed when ``WORLD_SIZE`` > 1 is in the environment (torchrun sets it, and
``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``): NCCL on CUDA, gloo on CPU.
Without it everything runs in one process and the collectives are identities.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import torch
import torch.distributed as dist
from torch import Tensor

from letsmap.errors import LetsMapError

T = TypeVar("T")

NO_CUDA = "'cuda' but no CUDA device is available on this machine; use 'auto' or 'cpu'"


@dataclass(frozen=True)
class DistContext:
    """Where this process sits: rank, world size and the device it computes on."""

    rank: int
    world_size: int
    device: torch.device
    owns_group: bool  # this context initialised the process group and must destroy it

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def pick_device(request: str, local_rank: int) -> torch.device:
    """``auto`` -> CUDA when present, CPU otherwise; ``cuda`` without a GPU is an error."""
    if request == "cpu" or (request == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise LetsMapError(f"runtime.device: {NO_CUDA}")
    torch.cuda.set_device(local_rank)
    return torch.device("cuda", local_rank)


def environment_world_size() -> int:
    """How many processes the environment (torchrun) says the run has; 1 outside torchrun."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def init_distributed(device_request: str = "auto") -> DistContext:
    """Join the process group described by the environment (or run alone)."""
    world_size = environment_world_size()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = pick_device(device_request, local_rank)
    if world_size <= 1:
        return DistContext(rank=0, world_size=1, device=device, owns_group=False)
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), device=device, owns_group=owns)


def shutdown(ctx: DistContext) -> None:
    """Leave the process group if this context created it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_sum(tensor: Tensor) -> Tensor:
    """The sum of ``tensor`` over ranks (a new tensor; identity when not distributed)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return tensor.clone()
    out = tensor.clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out


def any_rank(flag: bool, device: torch.device) -> bool:
    """True when ``flag`` is true on at least one rank (so every rank takes the same branch)."""
    return bool(all_reduce_sum(torch.tensor([float(flag)], device=device)).item() > 0)


def barrier() -> None:
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        dist.barrier()


class OtherRankFailed(LetsMapError):
    """Raised on every rank but 0 when rank 0 failed in work only it does (its own message says why)."""


def on_main_rank(ctx: DistContext, action: Callable[[], T]) -> T | None:
    """``action()`` on rank 0 alone (the others get None). An error there is raised on every rank, each rank
    learning of it through one all-reduce, so no rank waits in its next collective for a rank that stopped."""
    result: T | None = None
    failure: BaseException | None = None
    if ctx.is_main:
        try:
            result = action()
        except BaseException as error:  # noqa: BLE001 - re-raised below, on rank 0 as it was
            failure = error
    if ctx.distributed and any_rank(failure is not None, ctx.device) and failure is None:
        raise OtherRankFailed(f"rank {ctx.rank}: rank 0 failed in work only it does (its message says why)")
    if failure is not None:
        raise failure
    return result


def visible_to_every_rank(path: Path, ctx: DistContext) -> bool:
    """Whether a file rank 0 writes at ``path`` reads back the same on every rank: one filesystem for every
    node, which the run folder needs (every rank reads rank 0's checkpoints between stages and on resume)."""
    if not ctx.distributed:
        return True
    token: list[str | None] = [uuid.uuid4().hex if ctx.is_main else None]
    dist.broadcast_object_list(token)
    on_main_rank(ctx, lambda: path.write_text(str(token[0]), encoding="utf-8"))
    barrier()
    try:
        seen = path.read_text(encoding="utf-8") == token[0]
    except OSError:
        seen = False
    barrier()
    if ctx.is_main:
        path.unlink(missing_ok=True)
    return not any_rank(not seen, ctx.device)


def torchrun_command(nproc: int, module_args: Sequence[str]) -> list[str]:
    """The command that runs ``python -m <module_args>`` in ``nproc`` processes through torchrun."""
    launcher = shutil.which("torchrun")
    head = [launcher] if launcher else [sys.executable, "-m", "torch.distributed.run"]
    return [*head, "--standalone", f"--nproc-per-node={nproc}", "-m", *module_args]


def launch_torchrun(nproc: int, module_args: Sequence[str]) -> int:
    """Run the command of ``torchrun_command`` and return its exit code."""
    return subprocess.call(torchrun_command(nproc, module_args))
