"""Priors against numbers worked out by hand: depth medians and their AbsRel, the BEV majority per cell."""

from __future__ import annotations

import pytest
import torch

from letsmap.engine.metrics import ConfusionMatrix, DepthMetrics
from letsmap.engine.priors import (
    CONSTANT_DEPTH,
    MAJORITY_CLASS,
    ROW_DEPTH,
    fit_bev_prior,
    fit_depth_priors,
    fit_priors,
    spread,
)
from tests.engine import toy_engine
from tests.engine.engine_fixtures import toy_plugins, toy_recipe

RANGE = (1.0, 10.0)
# two training truth maps [2, 3]; 0 is invalid, 50 lies beyond far
TRAIN = [torch.tensor([[1.0, 2.0, 3.0], [4.0, 0.0, 6.0]]), torch.tensor([[2.0, 2.0, 50.0], [8.0, 4.0, 4.0]])]
# scored: 1 2 2 2 3 4 4 4 6 8 -> median (3 + 4) / 2; row 0: 1 2 2 2 3 -> 2; row 1: 4 4 4 6 8 -> 4
VAL = torch.tensor([[[2.0, 7.0, 0.0], [4.0, 5.0, 20.0]]])  # scored: 2, 7 (row 0) and 4, 5 (row 1)


def test_depth_priors_by_hand() -> None:
    priors = fit_depth_priors(TRAIN, RANGE)
    assert priors.median == 3.5 and priors.row_medians.tolist() == [2.0, 4.0] and priors.frames == 2
    scores = {}
    for label, guess in priors.predictions(VAL).items():
        metrics = DepthMetrics(depth_range=RANGE)
        metrics.update(guess, VAL)
        scores[label] = metrics.summary()
    constant, rows = scores[CONSTANT_DEPTH], scores[ROW_DEPTH]
    assert constant["depth/abs_rel"] == pytest.approx((1.5 / 2 + 3.5 / 7 + 0.5 / 4 + 1.5 / 5) / 4)
    assert constant["depth/delta1"] == 0.25  # only 4 / 3.5 < 1.25
    assert rows["depth/abs_rel"] == pytest.approx((0 + 5 / 7 + 0 + 1 / 5) / 4)
    assert rows["depth/delta1"] == 0.5  # 2 = 2 and 4 = 4; 5 / 4 = 1.25 is not below 1.25
    assert rows["depth/rmse"] == pytest.approx(((25 + 1) / 4) ** 0.5)


def test_depth_priors_without_a_range_take_every_valid_pixel_and_rows_without_truth_take_the_median() -> None:
    priors = fit_depth_priors([torch.tensor([[0.0, 0.0], [1.0, 50.0]])], None)
    assert priors.median == 25.5 and priors.row_medians.tolist() == [25.5, 25.5]
    assert fit_depth_priors([torch.zeros(2, 2)], None) is None and fit_depth_priors([], None) is None


def test_bev_majority_prior_by_hand() -> None:
    labels = [
        torch.tensor([[0, 1, 3], [255, 2, 5]]),
        torch.tensor([[0, 2, 1], [255, 255, 4]]),
        torch.tensor([[1, 2, 255], [255, 255, 5]]),
    ]
    prior = fit_bev_prior(labels)
    # (0, 2): 3 and 1 tie -> the lower class 1; (1, 0): only ever ignored -> 255; (1, 1): 2 beats two ignores
    assert prior.classes.tolist() == [[0, 2, 1], [255, 2, 5]] and prior.frames == 3
    truth = torch.tensor([[[0, 2, 1], [0, 3, 5]]])
    matrix = ConfusionMatrix()
    matrix.update(prior.predictions(truth)[MAJORITY_CLASS], truth)
    iou = matrix.iou()
    assert iou[0] == 0.5  # the never-labelled cell predicts nothing: a miss, not a guess of class 7
    assert iou[2] == 0.5 and iou[3] == 0.0 and iou[5] == 1.0 and iou[7].isnan()  # (1, 1): 2 for a 3


def test_confusion_matrix_counts_predictions_outside_the_classes_as_misses() -> None:
    matrix = ConfusionMatrix(num_classes=2)
    matrix.update(torch.tensor([0, 255, 1]), torch.tensor([0, 0, 1]))
    assert matrix.matrix.tolist() == [[1, 0], [0, 1]] and matrix.missed.tolist() == [1, 0]
    assert matrix.iou().tolist() == [0.5, 1.0]


def test_depth_metrics_count_only_truth_within_the_range() -> None:
    truth = torch.tensor([0.5, 2.0, 4.0, 50.0, 0.0])
    prediction = torch.tensor([1.0, 2.2, 2.0, 40.0, 3.0])
    ranged, everything = DepthMetrics(depth_range=RANGE), DepthMetrics()
    ranged.update(prediction, truth)
    everything.update(prediction, truth)
    assert ranged.summary()["depth/abs_rel"] == pytest.approx((0.1 + 0.5) / 2)
    assert (ranged.summary()["depth/near"], ranged.summary()["depth/far"]) == RANGE
    assert everything.summary()["depth/abs_rel"] == pytest.approx((1.0 + 0.1 + 0.5 + 0.2) / 4)
    assert "depth/near" not in everything.summary()


def test_prior_frames_are_capped_evenly_and_the_bev_prior_uses_the_stage_labels() -> None:
    assert spread([str(i) for i in range(10)], 4) == ["0", "2", "5", "7"]
    assert spread(["a", "b"], 4) == ["a", "b"]
    plugins = toy_plugins()
    recipe = toy_recipe(plugins)
    source = plugins.registry.build("dataset", recipe.data)
    finetune = recipe.stages[1]  # fraction 0.5 of 16 labelled windows
    priors = fit_priors(source, finetune, depth=True, bev=True, depth_range=RANGE, limit=5)
    assert priors.depth.frames == 5 and priors.bev.frames == 5
    again = fit_priors(source, finetune, depth=True, bev=True, depth_range=RANGE, limit=5)
    assert torch.equal(priors.bev.classes, again.bev.classes) and priors.depth.median == again.depth.median
    assert fit_priors(source, finetune, depth=True, bev=True, depth_range=RANGE).bev.frames == 8
    assert fit_priors(source, recipe.stages[0], depth=True, bev=False, depth_range=RANGE).bev is None
    no_depth = plugins.registry.build("dataset", toy_engine.ToyWindowsConfig(depth=False))
    assert fit_priors(no_depth, finetune, depth=True, bev=False, depth_range=RANGE).depth is None
