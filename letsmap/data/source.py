"""What a dataset plugin's factory returns (a DatasetSource) and the torch Dataset over it.

A source indexes one dataset on disk once (calibration, poses, splits) and then builds any
temporal window on demand, so it can be pickled into DataLoader workers cheaply. Ids are the
id of timestep 0 of a window (``<seq>;<%010d frame>`` for KITTI-360, a sample token for
nuScenes).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch.utils.data import Dataset

from letsmap.data.batch import Sample


class DatasetSource(ABC):
    """One dataset on disk, seen as temporal windows keyed by the id of their first frame."""

    @abstractmethod
    def ids(self, split: str) -> list[str]:
        """Ids whose full window exists in ``split`` ("train", "val"), in a stable order."""

    @abstractmethod
    def labelled_ids(self, split: str) -> list[str]:
        """The subset of ``ids(split)`` that has a BEV label at timestep 0."""

    @abstractmethod
    def group(self, sample_id: str) -> str:
        """The sequence (KITTI-360) or scene (nuScenes) an id belongs to."""

    @abstractmethod
    def fixed_split(self, name: str) -> list[str]:
        """Ids of a split file shipped with the labels (e.g. SkyEye's ``train_1``)."""

    @abstractmethod
    def window(self, sample_id: str) -> Sample:
        """The window starting at ``sample_id``: images ``[T, C, 3, H, W]``, poses, labels."""


class WindowDataset(Dataset[Sample]):
    """Map-style dataset of the windows of ``ids``; wrap it in a DataLoader with ``collate``."""

    def __init__(self, source: DatasetSource, ids: list[str]) -> None:
        self.source = source
        self.ids = list(ids)

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: int) -> Sample:
        return self.source.window(self.ids[index])
