"""Evaluation metrics: a BEV confusion matrix (IoU per class, mIoU) and depth errors.

Both accumulate plain sums, so ranks all-reduce them before the final numbers are read
(``reduce`` is e.g. ``letsmap.engine.distributed.all_reduce_sum``). Tables follow the paper's
layout: one row per evaluated model, the 8 KITTI-360-BEV classes as columns, then mIoU, in %.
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
    """``matrix[t, p]`` counts pixels of true class t predicted as p; truth 255 is ignored."""

    def __init__(self, num_classes: int = len(BEV_CLASSES), device: torch.device | str = "cpu") -> None:
        self.num_classes = num_classes
        self.matrix = torch.zeros(num_classes, num_classes, dtype=torch.int64, device=device)

    def update(self, prediction: Tensor, truth: Tensor) -> None:
        """Add one batch: ``prediction`` and ``truth`` are class maps of the same shape."""
        if prediction.shape != truth.shape:
            raise ValueError(f"prediction {tuple(prediction.shape)} and truth {tuple(truth.shape)} differ in shape")
        valid = truth != IGNORE_INDEX
        t = truth[valid].long()
        if t.numel() and (t.min() < 0 or t.max() >= self.num_classes):
            raise ValueError(f"truth holds classes outside 0..{self.num_classes - 1} (and {IGNORE_INDEX} = ignore)")
        p = prediction[valid].long().clamp(0, self.num_classes - 1)
        counts = torch.bincount(t * self.num_classes + p, minlength=self.num_classes**2)
        self.matrix += counts.view(self.num_classes, self.num_classes).to(self.matrix.device)

    def reduce(self, reduce: Reduce) -> None:
        """Sum the matrix over ranks in place."""
        self.matrix = reduce(self.matrix)

    def iou(self) -> Tensor:
        """IoU per class ``[K]`` float64: diag / (row + col - diag); NaN where a class never occurs."""
        m = self.matrix.double()
        diag = m.diagonal()
        union = m.sum(0) + m.sum(1) - diag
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


class DepthMetrics:
    """AbsRel, RMSE and the share of pixels with max(d/d*, d*/d) < 1.25, over pixels with truth > 0."""

    def __init__(self, device: torch.device | str = "cpu") -> None:
        # [abs_rel sum, squared error sum, delta<1.25 count, pixel count]
        self.sums = torch.zeros(4, dtype=torch.float64, device=device)

    def update(self, prediction: Tensor, truth: Tensor) -> None:
        """Add one batch of depth maps in metres (same shape; truth 0 = invalid)."""
        if prediction.shape != truth.shape:
            raise ValueError(f"depth prediction {tuple(prediction.shape)} and truth {tuple(truth.shape)} differ")
        valid = truth > 0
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
        """``{"depth/abs_rel", "depth/rmse", "depth/delta1"}``; empty when no pixel had truth."""
        n = float(self.sums[3])
        if n == 0:
            return {}
        return {
            "depth/abs_rel": float(self.sums[0]) / n,
            "depth/rmse": (float(self.sums[1]) / n) ** 0.5,
            "depth/delta1": float(self.sums[2]) / n,
        }


def markdown_table(rows: Mapping[str, Mapping[str, float]]) -> str:
    """Rows ``{label: summary}`` -> a Markdown table in the paper's layout (%); depth columns if a row has them."""
    header = ["Model", *BEV_TABLE_HEADERS, "mIoU"]
    depth_cols = [("depth/abs_rel", "AbsRel", 1.0), ("depth/rmse", "RMSE [m]", 1.0), ("depth/delta1", "δ<1.25", 100.0)]
    shown_depth = [c for c in depth_cols if any(c[0] in r for r in rows.values())]
    header += [title for _, title, _ in shown_depth]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    for label, summary in rows.items():
        cells = [label, *(_percent(summary.get(f"iou/{name}")) for name in BEV_CLASSES), _percent(summary.get("miou"))]
        for key, _, scale in shown_depth:
            value = summary.get(key)
            cells.append("-" if value is None else f"{value * scale:.3f}" if scale == 1.0 else f"{value * scale:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.2f}"


def write_tables(directory: Path, name: str, rows: Mapping[str, Mapping[str, float]]) -> None:
    """Write ``<name>.json`` (the raw summaries) and ``<name>.md`` (the paper-layout table)."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{name}.json").write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    text = f"# {name}\n\nIoU per class and mIoU in %.\n\n" + markdown_table(rows)
    (directory / f"{name}.md").write_text(text, encoding="utf-8")
