"""Evaluation metrics: a BEV confusion matrix (IoU per class, mIoU) and depth errors.

Both accumulate plain sums, so ranks all-reduce them before the final numbers are read
(``reduce`` is e.g. ``letsmap.engine.distributed.all_reduce_sum``). Tables follow the paper's
layout: one row per evaluated model (and per prior), the 8 KITTI-360-BEV classes as columns, then
mIoU, in %; BEV columns appear only when a row has IoU values, depth columns only when one has depth.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
from torch import Tensor

from letsmap.palette import BEV_CLASSES, BEV_TABLE_HEADERS, IGNORE_INDEX

Reduce = Callable[[Tensor], Tensor]


class ConfusionMatrix:
    """``matrix[t, p]`` counts pixels of true class t predicted as p; truth 255 is ignored.

    A prediction outside ``0..K-1`` (e.g. 255 = no prediction, from a prior that never saw a
    label in that cell) is a miss: ``missed[t]`` counts it, it adds to no predicted class.
    """

    def __init__(self, num_classes: int = len(BEV_CLASSES), device: torch.device | str = "cpu") -> None:
        self.num_classes = num_classes
        self.matrix = torch.zeros(num_classes, num_classes, dtype=torch.int64, device=device)
        self.missed = torch.zeros(num_classes, dtype=torch.int64, device=device)

    def update(self, prediction: Tensor, truth: Tensor) -> None:
        """Add one batch: ``prediction`` and ``truth`` are class maps of the same shape."""
        if prediction.shape != truth.shape:
            raise ValueError(f"prediction {tuple(prediction.shape)} and truth {tuple(truth.shape)} differ in shape")
        valid = truth != IGNORE_INDEX
        t = truth[valid].long()
        if t.numel() and (t.min() < 0 or t.max() >= self.num_classes):
            raise ValueError(f"truth holds classes outside 0..{self.num_classes - 1} (and {IGNORE_INDEX} = ignore)")
        p = prediction[valid].long()
        known = (p >= 0) & (p < self.num_classes)
        counts = torch.bincount(t[known] * self.num_classes + p[known], minlength=self.num_classes**2)
        self.matrix += counts.view(self.num_classes, self.num_classes).to(self.matrix.device)
        self.missed += torch.bincount(t[~known], minlength=self.num_classes).to(self.missed.device)

    def reduce(self, reduce: Reduce) -> None:
        """Sum the counts over ranks in place."""
        self.matrix = reduce(self.matrix)
        self.missed = reduce(self.missed)

    def iou(self) -> Tensor:
        """IoU per class ``[K]`` float64: diag / (truth + predicted - diag); NaN where a class never occurs."""
        m = self.matrix.double()
        diag = m.diagonal()
        union = m.sum(0) + m.sum(1) + self.missed.double() - diag
        return torch.where(union > 0, diag / union.clamp(min=1), torch.full_like(diag, float("nan")))

    def miou(self) -> float:
        """Mean IoU over all classes (a class absent from truth and prediction counts as 0)."""
        return float(torch.nan_to_num(self.iou(), nan=0.0).mean())

    def summary(self) -> dict[str, float]:
        """``{"iou/<class>": ..., "miou": ...}`` as fractions in [0, 1]."""
        names = BEV_CLASSES if self.num_classes == len(BEV_CLASSES) else tuple(map(str, range(self.num_classes)))
        out = {f"iou/{name}": float(v) for name, v in zip(names, torch.nan_to_num(self.iou(), nan=0.0), strict=True)}
        out["miou"] = self.miou()
        return out


VISIBLE_CELL = 0  # a visibility layer's value for a cell camera 0 sees (1 occluded, 2 outside its frustum)


class BevScores:
    """The BEV metrics of one row: mIoU over every scored cell (the headline), over the visible cells alone
    (where the batch has a visibility layer) and the number of classes present in the truth."""

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.all = ConfusionMatrix(device=device)
        self.visible = ConfusionMatrix(device=device)
        self.has_visibility = False

    def update(self, prediction: Tensor, truth: Tensor, visibility: Tensor | None) -> None:
        """Add a batch of class maps ``[B, R, C]``; ``visibility [B, R, C]`` (or None) selects the visible cells."""
        self.all.update(prediction, truth)
        if visibility is not None:
            self.has_visibility = True
            self.visible.update(prediction, torch.where(visibility == VISIBLE_CELL, truth, IGNORE_INDEX))

    def reduce(self, reduce: Reduce) -> None:
        self.all.reduce(reduce)
        self.visible.reduce(reduce)

    def summary(self) -> dict[str, float]:
        """``iou/<class>``, ``miou``, ``bev/classes`` (present in truth) and, with visibility, ``bev/visible_miou``."""
        out = {**self.all.summary(), "bev/classes": float((self.all.matrix.sum(1) + self.all.missed > 0).sum())}
        if self.has_visibility:
            out["bev/visible_miou"] = self.visible.miou()
        return out


DepthRange = tuple[float, float]  # (near, far) in metres


def scored_depth(truth: Tensor, depth_range: DepthRange | None) -> Tensor:
    """Which truth pixels count: truth > 0 (0 = invalid) and, with a range, near <= truth <= far."""
    valid = truth > 0
    if depth_range is not None:
        near, far = depth_range
        valid &= (truth >= near) & (truth <= far)
    return valid


class DepthMetrics:
    """AbsRel, RMSE and the share of pixels with max(d/d*, d*/d) < 1.25, over the scored truth pixels.

    ``depth_range`` (near, far): only truth within it counts (a field renders nothing outside its
    [near, far], so truth beyond ``far`` would score the range, not the model); None: all truth > 0.
    """

    def __init__(self, device: torch.device | str = "cpu", depth_range: DepthRange | None = None) -> None:
        self.depth_range = depth_range
        # [abs_rel sum, squared error sum, delta<1.25 count, pixel count]
        self.sums = torch.zeros(4, dtype=torch.float64, device=device)

    def update(self, prediction: Tensor, truth: Tensor) -> None:
        """Add one batch of depth maps in metres (same shape; truth 0 = invalid)."""
        if prediction.shape != truth.shape:
            raise ValueError(f"depth prediction {tuple(prediction.shape)} and truth {tuple(truth.shape)} differ")
        valid = scored_depth(truth, self.depth_range)
        d_true = truth[valid].double()
        d_pred = prediction[valid].double().clamp(min=1e-6)
        ratio = torch.maximum(d_pred / d_true, d_true / d_pred)
        batch = torch.stack(
            [
                ((d_pred - d_true).abs() / d_true).sum(),
                ((d_pred - d_true) ** 2).sum(),
                (ratio < 1.25).double().sum(),
                torch.tensor(float(d_true.numel()), dtype=torch.float64, device=d_true.device),
            ]
        )
        self.sums += batch.to(self.sums.device)

    def reduce(self, reduce: Reduce) -> None:
        self.sums = reduce(self.sums)

    def summary(self) -> dict[str, float]:
        """``depth/abs_rel``, ``depth/rmse``, ``depth/delta1`` (+ ``depth/near``, ``depth/far``); {} if none."""
        n = float(self.sums[3])
        if n == 0:
            return {}
        out = {
            "depth/abs_rel": float(self.sums[0]) / n,
            "depth/rmse": (float(self.sums[1]) / n) ** 0.5,
            "depth/delta1": float(self.sums[2]) / n,
        }
        if self.depth_range is not None:
            out["depth/near"], out["depth/far"] = map(float, self.depth_range)
        return out


SCALAR_COLUMNS = (
    ("bev/visible_miou", "mIoU visible", ".2f", 100.0),
    ("bev/classes", "Classes", ".0f", 1.0),
    ("bev/unseen", "Unseen labels", ".2f", 100.0),
    ("depth/abs_rel", "AbsRel", ".3f", 1.0),
    ("depth/rmse", "RMSE [m]", ".3f", 1.0),
    ("depth/delta1", "δ<1.25", ".2f", 100.0),
    ("val/pretext_loss", "Val. pretext loss", ".4f", 1.0),
    ("probe/fv_miou", "FV probe mIoU", ".2f", 100.0),
)


def markdown_table(rows: Mapping[str, Mapping[str, float]]) -> str:
    """Rows ``{label: summary}`` -> a Markdown table in the paper's layout (%).

    BEV columns (IoU per class, mIoU) only if a row has them; each other column (unseen labels, depth, loss)
    only if a row has it.
    """
    bev = any("miou" in r for r in rows.values())
    shown = [c for c in SCALAR_COLUMNS if any(c[0] in r for r in rows.values())]
    header = ["Model", *((*BEV_TABLE_HEADERS, "mIoU") if bev else ()), *(title for _, title, _, _ in shown)]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    for label, summary in rows.items():
        cells = [label]
        if bev:
            cells += [_percent(summary.get(f"iou/{name}")) for name in BEV_CLASSES] + [_percent(summary.get("miou"))]
        for key, _, spec, scale in shown:
            value = summary.get(key)
            cells.append("-" if value is None else format(value * scale, spec))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.2f}"


def table_notes(rows: Mapping[str, Mapping[str, float]]) -> str:
    """The line under a table that says what its numbers are over (the depth range is read from the rows)."""
    notes = []
    if any("miou" in r for r in rows.values()):
        notes.append("IoU per class and mIoU in %.")
    if any("bev/visible_miou" in r for r in rows.values()):
        notes.append("mIoU visible: over the cells camera 0 sees (occluded ones left out); cells outside its "
                     "frustum are unlabelled. Classes: classes present in the truth (mIoU averages all 8).")
    if any("bev/unseen" in r for r in rows.values()):
        notes.append("Unseen labels: % of the labelled BEV cells outside the view of camera 0 at t0 (no valid voxel).")
    depth = [r for r in rows.values() if "depth/abs_rel" in r]
    if depth:
        ranged = next((r for r in depth if "depth/near" in r), None)
        where = (
            "all pixels with truth"
            if ranged is None
            else f"truth within [{ranged['depth/near']:g}, {ranged['depth/far']:g}] m"
        )
        notes.append(f"Depth over {where} (camera 0 at t0); δ<1.25 in %.")
    if any("probe/fv_miou" in r for r in rows.values()):
        notes.append("FV probe mIoU: a linear probe of camera 0's FV classes (8 BEV classes) on a pathway's frozen "
                     "features, fitted on training windows, scored on the validation windows (letsmap.engine.probe).")
    if any("val/pretext_loss" in r for r in rows.values()):
        notes.append("Val. pretext loss: the stage's weighted pretext losses on the validation windows (picks best).")
    return " ".join(notes)


def write_tables(
    directory: Path,
    name: str,
    rows: Mapping[str, Mapping[str, float]],
    notes: str = "",
) -> None:
    """Write ``<name>.json`` (the raw summaries) and ``<name>.md`` (the paper-layout table, notes under it)."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{name}.json").write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    under = " ".join(n for n in (table_notes(rows), notes) if n)
    text = f"# {name}\n\n" + markdown_table(rows) + (f"\n{under}\n" if under else "")
    (directory / f"{name}.md").write_text(text, encoding="utf-8")
