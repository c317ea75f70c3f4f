"""Chunked evaluation equals direct evaluation for tensor, tuple and named-tuple outputs."""

import torch

from letsmap.geometry import Masked, map_chunks


def test_map_chunks_matches_direct_evaluation_with_a_ragged_last_chunk() -> None:
    a, b = torch.rand(3, 10, 4), torch.rand(3, 10, 4)

    def tensor_fn(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return (x * y).sum(dim=-1)

    def tuple_fn(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return x + y, x.mean(dim=-1)

    def named_fn(x: torch.Tensor) -> Masked:
        return Masked(values=x, valid=x > 0.5)

    torch.testing.assert_close(map_chunks(tensor_fn, a, b, chunk_size=3, dim=1), tensor_fn(a, b))
    for got, expected in zip(map_chunks(tuple_fn, a, b, chunk_size=4, dim=1), tuple_fn(a, b), strict=True):
        torch.testing.assert_close(got, expected)
    named = map_chunks(named_fn, a, chunk_size=7, dim=1)
    assert isinstance(named, Masked)
    assert torch.equal(named.valid, a > 0.5)
