"""One small run of a built part per slot, checked against its contract in ``letsmap.parts``: the shapes
and types it must return for inputs a neighbour would give it. Each probe returns a scalar of the outputs,
so the suite can check that gradients reach the part's parameters."""

from __future__ import annotations

import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from letsmap.backbone import Backbone, map_problems
from letsmap.data.label_strategy import LabelStrategy, WindowPool
from letsmap.engine.loggers import RunLogger
from letsmap.geometry.voxels import VoxelGridSpec
from letsmap.parts import (
    Adapter,
    BevPrediction,
    DensityField,
    FeatureMap,
    FeatureSpec,
    HeadInputs,
    Lifting,
    PretextTask,
    VoxelFeatures,
)

SIZE, BATCH, CHANNELS, STRIDE = 64, 2, 8, 8  # a 64 x 64 image, its stride-8 feature map of 8 channels
GRID = VoxelGridSpec(voxel_size=1.0, nx=4, ny=2, nz=4, x_min=-2.0, y_min=-1.0, z_min=2.0)
INTRINSICS = torch.tensor([[32.0, 0.0, 32.0], [0.0, 32.0, 32.0], [0.0, 0.0, 1.0]]).expand(BATCH, 3, 3)


def feature_map(channels: int = CHANNELS, stride: int = STRIDE) -> FeatureMap:
    """An adapter's output as a field, a lifting or an image head receives it."""
    return FeatureMap(torch.randn(BATCH, channels, SIZE // stride, SIZE // stride), stride)


Probed = tuple[nn.Module, Tensor]  # the part, and a scalar of its outputs


def backbone(part: nn.Module) -> Probed:
    assert isinstance(part, Backbone), f"a backbone factory returns a letsmap.backbone.Backbone, got {type(part)}"
    m = part.input_multiple
    images = torch.rand(BATCH, 3, m, 2 * m)
    maps = part(images)
    problems = map_problems(part, maps, images)
    assert not problems, f"{type(part).__name__} on images {list(images.shape)}: " + "; ".join(problems)
    return part, sum(features.float().mean() for features in maps)


def adapter(builder: Callable[[FeatureSpec], Adapter]) -> Probed:
    strides, channels = (8, 16, 32), (8, 16, 32)
    part = builder(FeatureSpec(strides=strides, channels=channels))
    assert isinstance(part, Adapter), f"an adapter builder returns a letsmap.parts.Adapter, got {type(part)}"
    out = part([torch.randn(BATCH, c, SIZE // s, SIZE // s) for c, s in zip(channels, strides, strict=True)])
    name = type(part).__name__
    assert isinstance(out, FeatureMap), f"{name} returns {type(out).__name__}, not a letsmap.parts.FeatureMap"
    assert out.stride == part.out_stride, f"{name}: its FeatureMap's stride {out.stride} is not out_stride"
    side = SIZE // part.out_stride
    want = [BATCH, part.out_channels, side, side]
    assert list(out.features.shape) == want, f"{name}: features {list(out.features.shape)}, want {want}"
    return part, out.features.mean()


def field(builder: Callable[[int], DensityField]) -> Probed:
    part = builder(CHANNELS)
    assert isinstance(part, DensityField), f"a field builder returns a letsmap.parts.DensityField, got {type(part)}"
    span, low = torch.tensor([2.0, 2.0, part.far - part.near]), torch.tensor([-1.0, -1.0, part.near])
    points = torch.rand(BATCH, 16, 3) * span + low  # in front of the camera, between near and far
    sigma = part(feature_map(), points, INTRINSICS, (SIZE, SIZE))
    name = type(part).__name__
    assert list(sigma.shape) == [BATCH, 16], f"{name}: sigma {list(sigma.shape)}, want [B, N] = [{BATCH}, 16]"
    assert bool((sigma >= 0).all()), f"{name}: sigma must be >= 0"
    return part, sigma.mean()


def lifting(builder: Callable[[int], Lifting]) -> Probed:
    part = builder(CHANNELS)
    assert isinstance(part, Lifting), f"a lifting builder returns a letsmap.parts.Lifting, got {type(part)}"
    features = feature_map()
    density = torch.rand(BATCH, 1, *GRID.shape) + 0.1
    voxels = part(features, INTRINSICS, (SIZE, SIZE), GRID, density)
    name = type(part).__name__
    assert isinstance(voxels, VoxelFeatures), f"{name} returns {type(voxels).__name__}, not letsmap.parts.VoxelFeatures"
    want = [BATCH, part.out_channels, *GRID.shape]
    assert list(voxels.features.shape) == want, f"{name}: features {list(voxels.features.shape)}, want {want}"
    want = [BATCH, 1, *GRID.shape]
    assert list(voxels.valid.shape) == want, f"{name}: valid {list(voxels.valid.shape)}, want {want}"
    assert voxels.valid.dtype == torch.bool, f"{name}: valid is {voxels.valid.dtype}, want torch.bool"
    return part, voxels.features.mean()


def head(builder: Callable[[HeadInputs], nn.Module], role: str | None = None) -> Probed:
    """A head whose ``forward`` takes ``VoxelFeatures`` must give a ``BevPrediction``; one in the role
    ``fv_semantics`` takes a frustum ``[N, C, D, h, w]`` and the image size and gives FV logits ``[N, K, H, W]``;
    any other one takes a feature image ``[N, C, h, w]`` and the image size and gives pixels ``[N, 3, H, W]``
    (the RGB heads)."""
    part = builder(HeadInputs(channels=CHANNELS, stride=STRIDE, grid=GRID))
    takes = next(iter(typing.get_type_hints(part.forward).values()))
    if takes is VoxelFeatures:
        voxels = VoxelFeatures(torch.randn(BATCH, CHANNELS, *GRID.shape), torch.ones(BATCH, 1, *GRID.shape, dtype=bool))
        out = part(voxels)
        name = type(part).__name__
        assert isinstance(out, BevPrediction), f"{name} returns {type(out).__name__}, not letsmap.parts.BevPrediction"
        shape = list(out.logits.shape)
        assert len(shape) == 4 and shape[0] == BATCH, f"{name}: logits {shape}, want [B, K, Z, X] with B = {BATCH}"
        return part, out.logits.mean()
    if role == "fv_semantics":
        frustum = torch.randn(BATCH, CHANNELS, GRID.nz, SIZE // STRIDE, SIZE // STRIDE)
        logits = part(frustum, (SIZE, SIZE))
        shape = list(logits.shape)
        want = f"[N, K, H, W] with N = {BATCH}, H = W = {SIZE}"
        assert len(shape) == 4 and shape[0] == BATCH and shape[2:] == [SIZE, SIZE], (
            f"{type(part).__name__}: FV logits {shape}, want {want}"
        )
        return part, logits.mean()
    pixels = part(feature_map().features, (SIZE, SIZE))
    want = [BATCH, 3, SIZE, SIZE]
    assert list(pixels.shape) == want, f"{type(part).__name__}: pixels {list(pixels.shape)}, want {want} [N, 3, H, W]"
    return part, pixels.mean()


def pretext(task: nn.Module) -> None:
    """A pretext task runs on a whole model (tests/model): here, only its type."""
    assert isinstance(task, PretextTask), f"a pretext factory returns a letsmap.parts.PretextTask, got {type(task)}"


def logger(builder: Callable[[Path], RunLogger], root: Path) -> None:
    run_logger = builder(root)
    assert isinstance(run_logger, RunLogger), f"a logger builder returns a RunLogger, got {type(run_logger)}"
    run_logger.record({"stage": "pretrain", "step": 1, "loss": 0.5})
    run_logger.close()


def label_strategy(strategy: LabelStrategy) -> None:
    """A strategy picks ``budget`` distinct ids of a pool of two sequences, the same ones for the same seed."""
    assert isinstance(strategy, LabelStrategy), f"a label strategy factory returns a LabelStrategy: {type(strategy)}"
    pool = WindowPool(
        {"a": tuple(f"a;{i:04d}" for i in range(12)), "b": tuple(f"b;{i:04d}" for i in range(8))},
        torch.randn(20, CHANNELS, generator=torch.Generator().manual_seed(0)) if strategy.features else None,
    )
    reports: list[tuple[int, int]] = []
    first = list(strategy.select(pool, 5, 3, lambda done, total: reports.append((done, total))))
    assert len(set(first)) == 5 and set(first) <= set(pool.ids), f"5 distinct ids of the pool, got {first}"
    assert sorted(strategy.select(pool, 5, 3, lambda done, total: None)) == sorted(first), "the same seed, other ids"
    assert reports and reports[-1] == (5, 5), f"progress ends at (budget, budget), got {reports[-1:]}"


# slot -> probe of what its factory returns (a part, or a part builder); datasets need files, see their tests
PROBES: dict[str, Callable[..., Any]] = {
    "backbone": backbone, "adapter": adapter, "field": field, "lifting": lifting, "head": head,
    "pretext": pretext, "logger": logger, "label_strategy": label_strategy,
}  # fmt: skip
TRAINED = ("backbone", "adapter", "field", "lifting", "head")
