"""Train/val windows of one sequence, split by whole sequence or by a range of its frames.

With ``val_frames = (first, last)`` (inclusive) a window whose reference frame (its id's
frame) lies in the range is 'val'; every other window is 'train' unless it contains a frame of
the range, in which case it is dropped: no training window sees a validation frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Annotated

from pydantic import AfterValidator, NonNegativeInt


def _ordered(frames: tuple[int, int]) -> tuple[int, int]:
    if frames[0] > frames[1]:
        raise ValueError(f"val_frames must be [first, last] with first <= last, got {list(frames)}")
    return frames


ValFrames = Annotated[tuple[NonNegativeInt, NonNegativeInt], AfterValidator(_ordered)]


@dataclass
class WindowSplit:
    """Window ids per split, in the order they were added, and how many train windows were dropped."""

    train: list[str] = field(default_factory=list)
    val: list[str] = field(default_factory=list)
    dropped: int = 0  # would-be train windows containing a val frame

    def add(
        self, windows: Iterable[tuple[str, int, Sequence[int]]], whole_val: bool, val_frames: tuple[int, int] | None
    ) -> int:
        """Add ``(id, reference frame, frames)`` windows of one sequence (``whole_val``: all are val); returns
        how many of them were dropped."""
        dropped = 0
        for sample_id, reference, frames in windows:
            if whole_val:
                self.val.append(sample_id)
            elif val_frames is None:
                self.train.append(sample_id)
            elif val_frames[0] <= reference <= val_frames[1]:
                self.val.append(sample_id)
            elif any(val_frames[0] <= f <= val_frames[1] for f in frames):
                dropped += 1
            else:
                self.train.append(sample_id)
        self.dropped += dropped
        return dropped

    def ids(self, split: str, dataset: str) -> list[str]:
        """The ids of 'train' or 'val'; another name raises naming ``dataset``."""
        if split not in ("train", "val"):
            raise ValueError(f"{dataset}: unknown split {split!r}; expected 'train' or 'val'")
        return self.train if split == "train" else self.val
