"""One evaluation pass: BEV confusion matrix and depth errors over a split, all-reduced over ranks.

mIoU needs BEV truth (finetuning stages); depth metrics need true depth (synthetic data) and a
model with a geometric pathway. The first batch on rank 0 is also kept for pictures.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from letsmap.data.batch import Batch
from letsmap.engine.distributed import all_reduce_sum
from letsmap.engine.metrics import ConfusionMatrix, DepthMetrics
from letsmap.engine.precision import MixedPrecision


@dataclass
class PictureMaterial:
    """What the pictures of one evaluation are drawn from (first batch on rank 0)."""

    images: Tensor  # [B, 3, H, W] camera 0 at t0
    visuals: dict[str, Tensor] = field(default_factory=dict)
    bev_prediction: np.ndarray | None = None  # [B, R, C] classes
    bev_truth: np.ndarray | None = None  # [B, R, C]


@dataclass
class EvalResult:
    metrics: dict[str, float]
    confusion: ConfusionMatrix | None
    pictures: PictureMaterial | None


def has_geometry(model: nn.Module) -> bool:
    """Whether the model renders depth (it has a geometric pathway)."""
    return getattr(model, "geometric", None) is not None


@torch.no_grad()
def evaluate(
    model: nn.Module,
    pretexts: Sequence[nn.Module],
    batches: Iterable[Batch],
    device: torch.device,
    precision: MixedPrecision,
    semantic: bool,
    keep_pictures: bool,
) -> EvalResult:
    """Metrics over ``batches`` (this rank's share); every rank must call it (collectives inside)."""
    was_training = model.training
    model.eval()
    confusion = ConfusionMatrix(device=device) if semantic else None
    depth = DepthMetrics(device=device)
    pictures: PictureMaterial | None = None
    for batch in batches:
        batch = batch.to(device)
        with precision.autocast():
            logits = model.predict_bev(batch).logits if semantic and batch.bev is not None else None
            rendered = model.predict_depth(batch) if batch.depth is not None and has_geometry(model) else None
        if logits is not None and logits.shape[-2:] != batch.bev.shape[-2:]:  # labels finer than the grid
            logits = F.interpolate(logits.float(), size=batch.bev.shape[-2:], mode="bilinear", align_corners=False)
        prediction = logits.argmax(1) if logits is not None else None  # [B, R, C] at the labels' resolution
        if confusion is not None and prediction is not None:
            confusion.update(prediction, batch.bev)
        if rendered is not None:
            depth.update(rendered.float(), batch.depth[:, 0, 0])
        if keep_pictures and pictures is None:
            pictures = _picture_material(model, pretexts, batch, precision, prediction)
    if confusion is not None:
        confusion.reduce(all_reduce_sum)
    depth.reduce(all_reduce_sum)
    model.train(was_training)
    metrics = {**(confusion.summary() if confusion is not None else {}), **depth.summary()}
    return EvalResult(metrics=metrics, confusion=confusion, pictures=pictures)


def _picture_material(
    model: nn.Module, pretexts: Sequence[nn.Module], batch: Batch, precision: MixedPrecision, prediction: Tensor | None
) -> PictureMaterial:
    """The pretexts' visuals (masked input, reconstruction, depth) and BEV maps of one batch."""
    visuals: dict[str, Tensor] = {}
    with precision.autocast():
        for pretext in pretexts:
            visuals.update({k: v.float().cpu() for k, v in pretext(model, batch).visuals.items()})
        if has_geometry(model) and "depth" not in visuals:
            visuals["depth"] = model.predict_depth(batch).float().cpu()
    return PictureMaterial(
        images=batch.images[:, 0, 0].float().cpu(),
        visuals=visuals,
        bev_prediction=prediction.cpu().numpy().astype(np.uint8) if prediction is not None else None,
        bev_truth=batch.bev.cpu().numpy().astype(np.uint8) if prediction is not None else None,
    )
