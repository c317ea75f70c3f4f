"""A preview mosaic of a generated dataset: per timestep the four cameras, their depth, the BEV truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from letsmap.api import colourise_bev

from ..formats import kitti360_layout as layout
from ..formats import read_bev_label, read_depth_png, read_metadata, read_rgb, write_rgb
from .rig import CAMERA_NAMES
from .writer import dataset_roots, sequence_name


def colourise_depth(depth: np.ndarray, max_depth: float = 240.0) -> np.ndarray:
    """Depth [H, W] (m, 0 invalid) -> RGB uint8, near = bright (inverse depth, turbo); invalid and beyond
    ``max_depth`` black."""
    inverse = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-3), 0.0)
    scaled = np.clip(inverse / (1.0 / 2.0) * 255.0, 0, 255).astype(np.uint8)  # 2 m -> full scale
    rgb = cv2.cvtColor(cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    rgb[(depth <= 0) | (depth > max_depth)] = 0
    return rgb


def write_preview(dataset: Path, out_png: Path, sequence: str | None = None, timesteps: int = 3,
                  stride: int = 5) -> None:
    """Mosaic PNG: one band per timestep (every ``stride`` frames): cameras over depths, BEV on the right."""
    root, bev_root = dataset_roots(dataset)
    sequence = sequence or sequence_name(0)
    ortho = read_metadata(bev_root, "ortho")
    bands = []
    for step in range(timesteps):
        frame = step * stride
        images = [read_rgb(layout.image_path(root, sequence, c, frame, rectified=True)) for c in CAMERA_NAMES]
        depths = [colourise_depth(read_depth_png(layout.depth_path(root, sequence, c, frame))) for c in CAMERA_NAMES]
        grid = np.concatenate([np.concatenate(images, 1), np.concatenate(depths, 1)], 0)
        bev = colourise_bev(read_bev_label(bev_root, ortho.images[layout.sample_id_of(sequence, frame)]))
        height = grid.shape[0]
        width = max(int(round(bev.shape[1] * height / bev.shape[0])), 1)
        bev = cv2.resize(bev, (width, height), interpolation=cv2.INTER_NEAREST)
        bands.append(np.concatenate([grid, np.full((height, 4, 3), 255, np.uint8), bev], 1))
    write_rgb(out_png, np.concatenate(bands, 0))
