"""Metrics against independent computations: numpy bincount for the confusion matrix, numpy for depth."""

from __future__ import annotations

import numpy as np
import torch

from letsmap.engine.metrics import ConfusionMatrix, DepthMetrics, markdown_table, write_tables
from letsmap.palette import BEV_TABLE_HEADERS


def numpy_miou(pred: np.ndarray, truth: np.ndarray, k: int = 8) -> tuple[np.ndarray, float]:
    keep = truth != 255
    matrix = np.bincount(truth[keep] * k + pred[keep], minlength=k * k).reshape(k, k).astype(np.float64)
    inter = np.diag(matrix)
    union = matrix.sum(0) + matrix.sum(1) - inter
    iou = np.divide(inter, union, out=np.zeros(k), where=union > 0)
    return iou, float(iou.mean())


def test_miou_equals_a_numpy_confusion_matrix_on_random_labels_with_ignore() -> None:
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 8, size=(3, 20, 30))
    truth[rng.random(truth.shape) < 0.2] = 255
    pred = rng.integers(0, 8, size=truth.shape)
    cm = ConfusionMatrix()
    for i in range(3):  # accumulated batch by batch, as an evaluation does
        cm.update(torch.from_numpy(pred[i : i + 1]), torch.from_numpy(truth[i : i + 1]))
    iou, miou = numpy_miou(pred, truth)
    assert np.allclose(cm.iou().numpy(), iou, atol=1e-12)
    assert abs(cm.miou() - miou) < 1e-12
    assert int(cm.matrix.sum()) == int((truth != 255).sum())


def test_reduce_sums_matrices() -> None:
    cm = ConfusionMatrix(num_classes=2)
    cm.update(torch.tensor([0, 1, 1]), torch.tensor([0, 1, 0]))
    cm.reduce(lambda t: t * 2)  # as if a second rank saw the same pixels
    assert cm.matrix.tolist() == [[2, 2], [0, 2]]
    assert np.allclose(cm.iou().numpy(), [2 / 4, 2 / 4])


def test_depth_metrics_by_hand() -> None:
    truth = torch.tensor([[2.0, 4.0, 0.0]], dtype=torch.float64)  # the 0 is invalid
    pred = torch.tensor([[2.2, 2.0, 9.0]], dtype=torch.float64)
    m = DepthMetrics()
    m.update(pred, truth)
    s = m.summary()
    assert abs(s["depth/abs_rel"] - (0.1 + 0.5) / 2) < 1e-12
    assert abs(s["depth/rmse"] - ((0.04 + 4.0) / 2) ** 0.5) < 1e-12
    assert s["depth/delta1"] == 0.5  # 2.2/2 = 1.1 < 1.25; 4/2 = 2 is not


def test_tables_in_the_paper_layout(tmp_path) -> None:
    cm = ConfusionMatrix()
    cm.update(torch.arange(8), torch.arange(8))
    table = markdown_table({"ours": cm.summary()})
    header = table.splitlines()[0]
    assert header.split(" | ")[1 : 1 + 8] == list(BEV_TABLE_HEADERS)
    assert "| ours | 100.00 |" in table and table.rstrip().endswith("100.00 |")
    write_tables(tmp_path, "finetune", {"ours": cm.summary()})
    assert (tmp_path / "finetune.md").read_text().count("100.00") == 9
    assert '"miou": 1.0' in (tmp_path / "finetune.json").read_text()


def test_depth_only_tables_have_no_bev_columns_and_say_the_depth_range(tmp_path) -> None:
    depth = DepthMetrics(depth_range=(1.0, 40.0))
    depth.update(torch.tensor([2.0, 3.0]), torch.tensor([2.0, 4.0]))
    rows = {"pretrain @ step 4": {**depth.summary(), "val/pretext_loss": 0.25}, "prior: x": depth.summary()}
    header = markdown_table(rows).splitlines()[0]
    assert header == "| Model | AbsRel | RMSE [m] | δ<1.25 | Val. pretext loss |"
    assert "| prior: x | 0.125 | 0.707 | 50.00 | - |" in markdown_table(rows)
    write_tables(tmp_path, "pretrain", rows, "Priors fitted on 3 windows.")
    text = (tmp_path / "pretrain.md").read_text()
    assert "Depth over truth within [1, 40] m" in text and "mIoU" not in text and text.rstrip().endswith("3 windows.")
