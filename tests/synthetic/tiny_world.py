"""Options of the tiny synthetic worlds the tests generate (48x160 images, a handful of frames)."""

from __future__ import annotations

from letsmap.builtins.datasets.synthetic_world.options import BevOptions, SynthOptions


def tiny_options(**changes: object) -> SynthOptions:
    """Small enough to generate in about a second: 3x3 blocks, 48x160 images, a 30 m BEV grid."""
    base = dict(seed=3, sequences=2, frames=4, height=48, width=160, blocks=3,
                bev=BevOptions(resolution=0.25, rows=120, cols=120))
    base.update(changes)
    return SynthOptions(**base)
