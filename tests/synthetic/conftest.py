"""A tiny generated dataset shared by the synthetic-world tests (48x160, a handful of frames)."""

from __future__ import annotations

from pathlib import Path

import pytest

from letsmap.synthetic.options import BevOptions, SynthOptions
from letsmap.synthetic.writer import generate_dataset


def tiny_options(**changes: object) -> SynthOptions:
    """Small enough to generate in about a second: 3x3 blocks, 48x160 images, a 30 m BEV grid."""
    base = dict(seed=3, sequences=2, frames=4, height=48, width=160, blocks=3,
                bev=BevOptions(resolution=0.25, rows=120, cols=120))
    base.update(changes)
    return SynthOptions(**base)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SynthOptions]:
    options = tiny_options()
    out = tmp_path_factory.mktemp("synthetic")
    generate_dataset(out, options)
    return out, options
