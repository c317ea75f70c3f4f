"""Run a function over chunks of a large ray or point batch to bound peak memory."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor


def map_chunks(fn: Callable[..., Any], *inputs: Tensor, chunk_size: int, dim: int = 0) -> Any:
    """``fn(*inputs)`` computed on slices of ``chunk_size`` along ``dim`` and concatenated.

    ``dim`` is counted from the front and must exist, with the same meaning, in every input and
    in every output tensor. ``fn`` returns a tensor or a (named) tuple of tensors.
    """
    length = inputs[0].shape[dim]
    outputs = [
        fn(*(x.narrow(dim, start, min(chunk_size, length - start)) for x in inputs))
        for start in range(0, length, chunk_size)
    ]
    first = outputs[0]
    if isinstance(first, Tensor):
        return torch.cat(outputs, dim=dim)
    merged = [torch.cat(parts, dim=dim) for parts in zip(*outputs, strict=True)]
    return type(first)(*merged) if hasattr(first, "_fields") else tuple(merged)
