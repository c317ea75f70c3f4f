"""One evaluation pass: BEV confusion matrix, depth errors and pretext losses over a split, all-reduced over ranks.

mIoU needs BEV truth (finetuning stages); beside it, the share of labelled BEV cells in voxel columns
outside the view of camera 0 at t0 (the lifted view: those cells never get a valid voxel, so a crop of
the image's field of view shows here). Depth metrics need true depth (synthetic data) and a
model with a geometric pathway, and count truth within the field's [near, far]. Priors fitted on
the training truth (``letsmap.engine.priors``) are scored on the same windows with the same
metrics, and so are the ceilings (``letsmap.engine.ceilings``) where the batches carry camera 0's true
FV classes and depth. BEV rows report mIoU over every scored cell and, where the data has a visibility
layer, over the visible cells. A pretraining stage also gets its validation pretext loss, which picks its best
checkpoint. Randomness inside (pretext masks and patches) is seeded the same for every evaluation
and does not touch the caller's generators. The first batch on rank 0 is kept for pictures.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from letsmap.data.batch import Batch
from letsmap.engine.ceilings import ceiling_predictions
from letsmap.engine.distributed import all_reduce_sum
from letsmap.engine.metrics import BevScores, ConfusionMatrix, DepthMetrics, DepthRange
from letsmap.engine.precision import MixedPrecision
from letsmap.engine.priors import Priors
from letsmap.geometry.voxels import VoxelGridSpec, columns_in_view
from letsmap.palette import IGNORE_INDEX
from letsmap.parts import run_pretexts

EVAL_SEED = 0


@dataclass
class PictureMaterial:
    """What the pictures of one evaluation are drawn from (first batch on rank 0)."""

    images: Tensor  # [B, 3, H, W] camera 0 at t0
    visuals: dict[str, Tensor] = field(default_factory=dict)
    bev_prediction: np.ndarray | None = None  # [B, R, C] classes
    bev_truth: np.ndarray | None = None  # [B, R, C]
    depth_truth: Tensor | None = None  # [B, H, W] metres, 0 = none
    depth_range: DepthRange | None = None  # the field's (near, far): the pictures' fixed colour scale
    bev_references: dict[str, np.ndarray] = field(default_factory=dict)  # prior / ceiling label -> [B, R, C]
    frustum: tuple[float, float] | None = None  # x / z of camera 0's left and right image edges
    bev_extent: tuple[float, float, float, float] | None = None  # (x_min, x_max, z_min, z_max) of the BEV raster


@dataclass
class EvalResult:
    metrics: dict[str, float]
    confusion: ConfusionMatrix | None
    pictures: PictureMaterial | None
    priors: dict[str, dict[str, float]] = field(default_factory=dict)  # prior or ceiling label -> its metrics


def has_geometry(model: nn.Module) -> bool:
    """Whether the model renders depth (it has a geometric pathway)."""
    return getattr(model, "geometric", None) is not None


def field_depth_range(model: nn.Module) -> DepthRange | None:
    """The (near, far) the model's density field renders within; None without a field that says."""
    field_module = getattr(getattr(model, "geometric", None), "field", None)
    near, far = getattr(field_module, "near", None), getattr(field_module, "far", None)
    return (float(near), float(far)) if near is not None and far is not None else None


class _Scores:
    """The accumulators of one evaluation: the model's, each prior's and the pretext losses."""

    def __init__(self, device: torch.device, semantic: bool, depth_range: DepthRange | None, priors: Priors) -> None:
        self.device = device
        self.bev = BevScores(device=device) if semantic else None
        self.unseen = torch.zeros(2, dtype=torch.float64, device=device)  # [labelled cells unseen, labelled cells]
        self.depth = DepthMetrics(device=device, depth_range=depth_range)
        depth_labels = priors.depth.labels if priors.depth is not None else ()
        bev_labels = priors.bev.labels if semantic and priors.bev is not None else ()
        self.prior_depth = {label: DepthMetrics(device=device, depth_range=depth_range) for label in depth_labels}
        self.prior_bev = {label: BevScores(device=device) for label in bev_labels}
        self.ceiling_bev: dict[str, BevScores] = {}  # created by the first batch with FV classes and depth
        self.losses: dict[str, Tensor] = {}  # key -> [sum over windows, windows]

    def add_loss(self, key: str, value: float, windows: int, device: torch.device) -> None:
        total = self.losses.setdefault(key, torch.zeros(2, dtype=torch.float64, device=device))
        total += torch.tensor([value * windows, windows], dtype=torch.float64, device=device)

    def reduce(self) -> None:
        for bev in (self.bev, *self.prior_bev.values(), *self.ceiling_bev.values()):
            if bev is not None:
                bev.reduce(all_reduce_sum)
        for metrics in (self.depth, *self.prior_depth.values()):
            metrics.reduce(all_reduce_sum)
        self.losses = {key: all_reduce_sum(value) for key, value in sorted(self.losses.items())}
        self.unseen = all_reduce_sum(self.unseen)

    def model_metrics(self) -> dict[str, float]:
        losses = {key: float(v[0] / v[1]) for key, v in self.losses.items() if v[1] > 0}
        unseen = {"bev/unseen": float(self.unseen[0] / self.unseen[1])} if self.unseen[1] > 0 else {}
        semantic = self.bev.summary() if self.bev is not None else {}
        return {**semantic, **unseen, **self.depth.summary(), **losses}

    def prior_metrics(self) -> dict[str, dict[str, float]]:
        rows = {label: m.summary() for label, m in self.prior_depth.items()}
        rows.update({label: m.summary() for label, m in {**self.prior_bev, **self.ceiling_bev}.items()})
        return {label: row for label, row in rows.items() if row}


@torch.no_grad()
def evaluate(
    model: nn.Module,
    pretexts: Sequence[nn.Module],
    batches: Iterable[Batch],
    device: torch.device,
    precision: MixedPrecision,
    semantic: bool,
    keep_pictures: bool,
    depth_range: DepthRange | None = None,
    priors: Priors | None = None,
    loss_weights: Mapping[str, float] | None = None,
    ceilings: bool = True,
) -> EvalResult:
    """Metrics over ``batches`` (this rank's share); every rank must call it (collectives inside).

    ``depth_range``: only truth within it is scored (``field_depth_range(model)``; None: all truth).
    ``ceilings``: score the ceilings' rows (they depend on the data and the grid, not on the weights: a
    caller evaluating the same windows again may keep the first rows; pictures get them either way).
    ``loss_weights``: when given, also the mean over windows of ``sum_k w_k * loss_k`` of the pretexts
    (``val/pretext_loss``, weights default 1) and each pretext's loss (``val/loss/<kind>``).
    """
    was_training = model.training
    model.eval()
    scores = _Scores(device, semantic, depth_range, priors or Priors())
    pictures: PictureMaterial | None = None
    devices = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(EVAL_SEED)
        for batch in batches:
            batch = batch.to(device)
            with precision.autocast():
                logits, rendered = _predictions(model, batch, semantic)
                wanted = loss_weights is not None or (keep_pictures and pictures is None)
                outputs = []
                if wanted:
                    outputs = list(zip([p.kind for p in pretexts], run_pretexts(model, pretexts, batch), strict=True))
            if logits is not None and logits.shape[-2:] != batch.bev.shape[-2:]:  # labels finer than the grid
                logits = F.interpolate(logits.float(), size=batch.bev.shape[-2:], mode="bilinear", align_corners=False)
            prediction = logits.argmax(1) if logits is not None else None  # [B, R, C] at the labels' resolution
            prior_guesses = _score_batch(scores, batch, prediction, rendered, priors)
            drawn = keep_pictures and pictures is None
            guesses = _ceilings(scores if ceilings else None, model, batch) if prediction is not None and (
                ceilings or drawn) else {}
            grid = getattr(model, "grid", None)
            if prediction is not None and isinstance(grid, VoxelGridSpec):
                scores.unseen += unseen_labelled_cells(grid, batch)
            if loss_weights is not None:
                windows = batch.images.shape[0]
                total = sum(loss_weights.get(kind, 1.0) * float(out.loss) for kind, out in outputs)
                scores.add_loss("val/pretext_loss", total, windows, device)
                for kind, out in outputs:
                    scores.add_loss(f"val/loss/{kind}", float(out.loss), windows, device)
            if drawn:
                visuals = {k: _to_cpu(v) for _, out in outputs for k, v in out.visuals.items()}
                if rendered is not None:
                    visuals.setdefault("depth", rendered.float().cpu())
                elif has_geometry(model) and "depth" not in visuals:
                    with precision.autocast():
                        visuals["depth"] = model.predict_depth(batch).float().cpu()
                references = {**prior_guesses, **guesses}
                pictures = PictureMaterial(
                    images=batch.images[:, 0, 0].float().cpu(),
                    visuals=visuals,
                    bev_prediction=prediction.cpu().numpy().astype(np.uint8) if prediction is not None else None,
                    bev_truth=batch.bev.cpu().numpy().astype(np.uint8) if prediction is not None else None,
                    depth_truth=batch.depth[:, 0, 0].float().cpu() if batch.depth is not None else None,
                    depth_range=depth_range,
                    bev_references={k: v.cpu().numpy().astype(np.uint8) for k, v in references.items()},
                    frustum=_frustum(batch),
                    bev_extent=_extent(grid),
                )
    scores.reduce()
    model.train(was_training)
    return EvalResult(
        metrics=scores.model_metrics(),
        confusion=scores.bev.all if scores.bev is not None else None,
        pictures=pictures,
        priors=scores.prior_metrics(),
    )


def _frustum(batch: Batch) -> tuple[float, float]:
    """x / z of the left and right image edges of camera 0 (first window): the frustum drawn on BEV maps."""
    k = batch.intrinsics[0, 0].double()
    width = batch.images.shape[-1]
    return float(-(k[0, 2] + 0.5) / k[0, 0]), float((width - 0.5 - k[0, 2]) / k[0, 0])


def _extent(grid: object) -> tuple[float, float, float, float] | None:
    """The BEV raster's metric extent, taken to be the grid's footprint (as the BEV loss does)."""
    if not isinstance(grid, VoxelGridSpec):
        return None
    return grid.x_min, grid.x_max, grid.z_min, grid.z_max


def unseen_labelled_cells(grid: VoxelGridSpec, batch: Batch) -> Tensor:
    """``[unseen, labelled]`` counts of the batch's labelled BEV cells, unseen = in a voxel column outside the
    image of camera 0 at t0 (the raster is taken to span the grid's footprint, as the BEV loss does)."""
    batch_size = batch.images.shape[0]
    eye = torch.eye(4, device=batch.images.device).expand(batch_size, 1, 4, 4)  # camera 0 at t0 is the grid frame
    seen = columns_in_view(grid, batch.intrinsics[:, :1], eye, tuple(batch.images.shape[-2:]))  # [B, Z, X]
    seen = F.interpolate(seen[:, None].float(), size=batch.bev.shape[-2:], mode="nearest")[:, 0] > 0.5  # [B, R, C]
    labelled = batch.bev != IGNORE_INDEX
    return torch.stack([(labelled & ~seen).sum(), labelled.sum()]).to(torch.float64)


def _predictions(model: nn.Module, batch: Batch, semantic: bool) -> tuple[Tensor | None, Tensor | None]:
    """BEV logits ``[B, K, R, C]`` where the batch has BEV labels (and ``semantic``), rendered depth ``[B, H, W]``
    where it has depth truth and the model geometry; both from one encoder pass when both are wanted."""
    bev, depth = semantic and batch.bev is not None, batch.depth is not None and has_geometry(model)
    if bev and depth:
        prediction, rendered = model.predict_bev_and_depth(batch)
        return prediction.logits, rendered
    return model.predict_bev(batch).logits if bev else None, model.predict_depth(batch) if depth else None


def _ceilings(scores: _Scores | None, model: nn.Module, batch: Batch) -> dict[str, Tensor]:
    """The ceilings' class maps ``[B, R, C]`` where the batch has camera 0's FV classes and depth and the model a
    voxel grid (empty otherwise), added to ``scores``' ceiling rows unless it is None."""
    grid, stride = getattr(model, "grid", None), getattr(model, "lifted_stride", None)
    if batch.fv_semantics is None or batch.depth is None or not isinstance(grid, VoxelGridSpec) or stride is None:
        return {}
    guesses = ceiling_predictions(
        batch.fv_semantics[:, 0], batch.depth[:, 0, 0], batch.intrinsics[:, 0], grid, stride,
        tuple(batch.bev.shape[-2:]),
    )
    for label, guess in guesses.items() if scores is not None else ():
        row = scores.ceiling_bev.setdefault(label, BevScores(device=scores.device))
        row.update(guess.to(batch.bev.device), batch.bev, batch.bev_visibility)
    return guesses


def _to_cpu(visual: Tensor) -> Tensor:
    """A visual on the CPU, floats as float32 (half precision has no numpy colour maps); class maps stay integer."""
    return visual.detach().float().cpu() if visual.is_floating_point() else visual.detach().cpu()


def _score_batch(
    scores: _Scores, batch: Batch, prediction: Tensor | None, rendered: Tensor | None, priors: Priors | None
) -> dict[str, Tensor]:
    """Add one batch to the model's and the priors' metrics (priors on the windows the model is scored on);
    returns the BEV priors' class maps ``[B, R, C]`` (for the pictures)."""
    bev_guesses: dict[str, Tensor] = {}
    if scores.bev is not None and prediction is not None:
        scores.bev.update(prediction, batch.bev, batch.bev_visibility)
        if priors is not None and priors.bev is not None:
            bev_guesses = priors.bev.predictions(batch.bev)
            for label, guess in bev_guesses.items():
                scores.prior_bev[label].update(guess, batch.bev, batch.bev_visibility)
    if rendered is not None:
        truth = batch.depth[:, 0, 0]
        scores.depth.update(rendered.float(), truth)
        if priors is not None and priors.depth is not None:
            for label, guess in priors.depth.predictions(truth.float()).items():
                scores.prior_depth[label].update(guess, truth)
    return bev_guesses
