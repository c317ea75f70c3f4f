"""Schedules: the paper's multi-step epochs and factors, warmup and cosine."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from letsmap.engine.optim import lr_factor
from letsmap.recipe import ScheduleConfig


def test_paper_pretraining_schedule_is_half_the_base_from_15_and_a_fifth_from_18() -> None:
    """SkyEye's multistep_multigamma: lr = base x gamma_i from milestone i on, not a running product."""
    cfg = ScheduleConfig(name="multistep", milestones=[15, 18], factors=[0.5, 0.2])
    spe = 10
    per_epoch = [lr_factor(epoch * spe, cfg, spe, 200) for epoch in range(20)]
    assert per_epoch == [1.0] * 15 + [0.5] * 3 + [0.2] * 2
    assert lr_factor(149, cfg, spe, 200) == 1.0
    assert lr_factor(179, cfg, spe, 200) == 0.5


def test_compound_factor_mode_multiplies_the_factors() -> None:
    cfg = ScheduleConfig(name="multistep", milestones=[15, 18], factors=[0.5, 0.2], factor_mode="compound")
    assert lr_factor(170, cfg, 10, 200) == 0.5
    assert abs(lr_factor(180, cfg, 10, 200) - 0.1) < 1e-12


def test_warmup_then_cosine_to_the_floor() -> None:
    cfg = ScheduleConfig(name="cosine", warmup_steps=4, min_lr_ratio=0.1)
    assert [lr_factor(s, cfg, 10, 104) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert lr_factor(4, cfg, 10, 104) == 1.0
    assert abs(lr_factor(54, cfg, 10, 104) - 0.55) < 1e-12  # halfway: floor + (1 - floor) / 2
    assert abs(lr_factor(104, cfg, 10, 104) - 0.1) < 1e-12


def test_milestones_need_one_factor_each() -> None:
    with pytest.raises(ValidationError, match="2 milestones but 1 factors"):
        ScheduleConfig(milestones=[15, 18], factors=[0.5])
