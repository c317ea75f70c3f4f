"""A dataset's split as a clip: camera 0 at t0 of the windows of the split's first sequence, in order.

For the synthetic world that is its validation town driven end to end, the input of
``letsmap infer CLIP --out drive.mp4`` (``letsmap data clip RECIPE --out town.mp4``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from letsmap.data.formats.video import VideoFile
from letsmap.data.source import DatasetSource


def sequence_ids(source: DatasetSource, split: str, frames: int | None) -> list[str]:
    """The ids of the split's first sequence (group), in frame order, at most ``frames`` of them."""
    ids = source.ids(split)
    if not ids:
        raise ValueError(f"split '{split}' of this dataset has no windows")
    first = source.group(ids[0])
    chosen = sorted(i for i in ids if source.group(i) == first)
    return chosen[:frames] if frames is not None else chosen


def frame_rgb(source: DatasetSource, sample_id: str) -> np.ndarray:
    """Camera 0 at t0 of one window as RGB ``[H, W, 3]`` uint8 (the size the model is fed)."""
    image = source.window(sample_id).images[0, 0]  # [3, H, W] in [0, 1]
    return (image.permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)


def write_split_clip(source: DatasetSource, split: str, out: Path, frames: int | None, fps: float) -> int:
    """Write the clip of ``split`` to the video ``out``; returns the number of frames written."""
    with VideoFile(out, fps) as video:
        for sample_id in sequence_ids(source, split, frames):
            video.write(frame_rgb(source, sample_id))
    return video.frames
