"""bench/density_profile.py places a density against the true surface: checked on flat ground with known depth."""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

import pytest
import torch

from letsmap.engine.ceilings import subsamples_for, surface_points, true_density
from tests.engine.test_ceilings import GRID, K, _ground

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _density_profile() -> ModuleType:
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(BENCH))  # the bench scripts import their neighbours as top-level modules
        return importlib.import_module("density_profile")


def _profile(sigma: torch.Tensor | None) -> dict[str, float]:
    module = _density_profile()
    depth, classes = _ground()
    result = module.Profile()
    module.add_windows(result, classes, depth, K, sigma, GRID)
    return result.values()


def _surface() -> torch.Tensor:
    depth, classes = _ground()
    return true_density(surface_points(classes, depth, K, subsamples_for(*classes.shape[-2:])), GRID)


def test_the_true_surface_puts_all_its_weight_on_the_surface() -> None:
    values = _profile(None)
    assert values["weight on the surface"] == pytest.approx(1.0)
    assert values["in front"] == 0 and values["behind"] == 0
    assert values["surface: road"] > 0 and values["surface: sidewalk"] > 0 and values["surface: car"] == 0


def test_a_density_under_the_ground_is_placed_behind_it() -> None:
    surface = _surface()
    shifted = torch.zeros_like(surface)
    shifted[:, :, 7] = surface[:, :, 6]  # the ground's voxels moved 1 m down (y 2..3 m): under the ground
    values = _profile(shifted)
    assert values["weight on the surface"] < 0.2
    assert values["behind"] > 10 * max(values["in front"], 1e-6)
    far = values["+2 to +4 m"] + values["+4 to +8 m"]
    assert far > values["-1 to +0 m"] and far > values["-2 to -1 m"]


def test_a_uniform_density_spreads_its_weight_on_both_sides() -> None:
    values = _profile(torch.ones_like(_surface()))
    assert 0 < values["weight on the surface"] < 0.5
    assert values["in front"] == pytest.approx(values["behind"]) and values["in front"] > 0
