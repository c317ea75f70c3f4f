"""Depth pictures: one fixed [near, far] scale, a colour bar in metres, unrendered pixels as the greyed input."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import torch

from letsmap.engine.evaluation import EvalResult, PictureMaterial
from letsmap.engine.pictures import (
    BLUE,
    GREEN,
    depth_rgb,
    drawn_bev_predictions,
    read_bev,
    scale_ticks,
    write_bev,
    write_evaluation_pictures,
)
from letsmap.engine.run_folder import RunFolder
from letsmap.engine.step_hooks import EvaluationPictures

RANGE = (1.0, 40.0)


def test_depth_colours_are_fixed_by_near_and_far_not_by_the_image() -> None:
    background = torch.full((3, 1, 3), 0.5)
    wide = depth_rgb(torch.tensor([[1.0, 40.0, 0.0]]), RANGE, background)
    narrow = depth_rgb(torch.tensor([[1.0, 5.0, 0.0]]), RANGE, background)
    assert (wide[0, 0] == narrow[0, 0]).all()  # 1 m looks the same whatever else is in the picture
    assert int(wide[0, 0].sum()) > int(narrow[0, 1].sum()) > int(wide[0, 1].sum()) > 0  # near bright, far not black
    assert len(set(wide[0, 2].tolist())) == 1 and 0 < wide[0, 2, 0] < 128  # no value: the input, grey and dimmed
    clipped = depth_rgb(torch.tensor([[0.5, 90.0]]), RANGE, background[..., :2])
    assert (clipped[0, 0] == wide[0, 0]).all() and (clipped[0, 1] == wide[0, 1]).all()  # outside: the scale's ends


def test_a_depth_map_without_any_value_draws_the_greyed_input() -> None:
    background = torch.full((3, 2, 2), 0.5)
    drawn = depth_rgb(torch.tensor([[float("nan"), 0.0], [-1.0, float("nan")]]), RANGE, background)
    assert drawn.shape == (2, 2, 3) and len(set(drawn.reshape(-1).tolist())) == 1  # a model gone NaN: no crash


def test_colour_bar_ticks_start_at_near_end_at_far_and_never_crowd() -> None:
    ticks = scale_ticks(RANGE, 128)
    assert ticks[0] == (0, 1.0) and ticks[-1] == (127, 40.0)
    assert [d for _, d in ticks] == sorted(d for _, d in ticks)
    assert all(b[0] - a[0] >= 12 for a, b in zip(ticks, ticks[1:], strict=False))


def test_sparse_depth_patches_are_drawn_over_the_greyed_input_beside_the_truth(tmp_path: Path) -> None:
    images = torch.rand(1, 3, 16, 24)
    patches = torch.zeros(1, 16, 24)
    patches[:, 4:8, 4:8] = 3.0
    truth = torch.linspace(1.0, 60.0, 16 * 24).reshape(1, 16, 24)
    material = PictureMaterial(images=images, visuals={"depth_patches": patches}, depth_truth=truth, depth_range=RANGE)
    written = write_evaluation_pictures(tmp_path, material, None)
    assert [p.name for p in written] == ["0_input.png", "0_depth_patches.png"]
    picture = cv2.cvtColor(cv2.imread(str(tmp_path / "0_depth_patches.png")), cv2.COLOR_BGR2RGB)
    factor = 128 // 16  # enlarged to at least 128 rows; under an 18-row title strip
    assert picture.shape[0] == 2 * (18 + 16 * factor) and picture.shape[1] > 24 * factor  # truth below, bar right
    unrendered = picture[18 + 12 * factor, 20 * factor]
    rendered = picture[18 + 5 * factor, 5 * factor]
    assert len(set(unrendered.tolist())) == 1  # grey: the input, not black
    assert len(set(rendered.tolist())) > 1  # coloured
    assert np.abs(picture[18 + 5 * factor : 18 + 7 * factor, 5 * factor].astype(int) - rendered).max() == 0


def test_a_drawn_bev_map_reads_back_as_the_classes_it_was_drawn_from(tmp_path: Path) -> None:
    classes = np.random.default_rng(0).integers(0, 8, size=(2, 20, 12)).astype(np.uint8)
    classes[0, 0, 0] = 255  # void
    folder = RunFolder(tmp_path)
    for step, maps in ((2, classes), (4, classes[::-1])):
        for i, cells in enumerate(maps):
            write_bev(folder.pictures("finetune", step) / f"{i}_bev_prediction.png", cells)
    assert (read_bev(folder.pictures("finetune", 2) / "0_bev_prediction.png", (20, 12)) == classes[0]).all()
    assert (drawn_bev_predictions(folder, "finetune", 5, (20, 12)) == classes[::-1]).all()  # the latest before 5
    assert (drawn_bev_predictions(folder, "finetune", 4, (20, 12)) == classes).all()
    assert drawn_bev_predictions(folder, "finetune", 2, (20, 12)) is None  # nothing before the first
    assert drawn_bev_predictions(folder, "pretrain", 5, (20, 12)) is None  # another stage's pictures are not read


def test_a_resumed_stage_draws_its_improvement_map_against_the_evaluation_before_the_stop(tmp_path: Path) -> None:
    """A new EvaluationPictures hook (what a resumed run builds) reads its baseline from the run folder: its
    improvement map equals the one the uninterrupted run's hook drew, not an error map."""
    rng = np.random.default_rng(1)
    truth = rng.integers(0, 8, size=(1, 8, 8)).astype(np.uint8)
    before, after = truth.copy(), truth.copy()
    before[0, :4] = (truth[0, :4] + 1) % 8  # wrong in the top half, right below
    after[0, 4:] = (truth[0, 4:] + 1) % 8  # the other way round: green above, blue below

    def evaluation(prediction: np.ndarray) -> EvalResult:
        material = PictureMaterial(images=torch.rand(1, 3, 8, 8), bev_prediction=prediction, bev_truth=truth)
        return EvalResult(metrics={}, confusion=None, pictures=material)

    def improvement(out: Path, hooks: list[EvaluationPictures]) -> bytes:
        for hook, (step, prediction) in zip(hooks, ((2, before), (4, after)), strict=True):
            hook.after_evaluation(SimpleNamespace(stage=SimpleNamespace(name="finetune")), step, evaluation(prediction))
        return (out / "pictures" / "finetune" / "step_00000004" / "0_improvement.png").read_bytes()

    def runner(out: Path) -> SimpleNamespace:
        return SimpleNamespace(folder=RunFolder(out), log=SimpleNamespace(pictures=lambda *args: None))

    straight = improvement(tmp_path / "straight", [EvaluationPictures(runner(tmp_path / "straight"))] * 2)
    resumed = [EvaluationPictures(runner(tmp_path / "resumed")), EvaluationPictures(runner(tmp_path / "resumed"))]
    assert improvement(tmp_path / "resumed", resumed) == straight
    drawn = cv2.cvtColor(cv2.imdecode(np.frombuffer(straight, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    colours = {tuple(int(v) for v in c) for c in drawn.reshape(-1, 3)}
    assert {GREEN, BLUE} <= colours  # against the baseline; an error map has neither
