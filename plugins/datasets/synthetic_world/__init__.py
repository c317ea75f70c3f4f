"""Procedural synthetic driving world written in the KITTI-360 + KITTI-360-BEV layouts.

``generate_dataset(out, SynthOptions(...), progress)`` writes ``out/kitti360`` and
``out/kitti360_bev`` (see ``writer``); ``write_preview(out, png)`` draws a
mosaic of cameras, depths and BEV truth.
"""

from .options import BevOptions, RigOptions, SynthOptions
from .preview import write_preview
from .writer import dataset_roots, generate_dataset

__all__ = ["BevOptions", "RigOptions", "SynthOptions", "dataset_roots", "generate_dataset", "write_preview"]
