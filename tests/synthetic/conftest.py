"""A tiny generated dataset shared by the synthetic-world tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from letsmap.builtins.datasets.synthetic_world.options import SynthOptions
from letsmap.builtins.datasets.synthetic_world.writer import generate_dataset
from tests.synthetic.tiny_world import tiny_options


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SynthOptions]:
    options = tiny_options()
    out = tmp_path_factory.mktemp("synthetic")
    generate_dataset(out, options)
    return out, options
