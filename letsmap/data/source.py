"""What a dataset plugin's factory returns (a DatasetSource) and the torch Dataset over it.

A source indexes one dataset on disk once (calibration, poses, splits) and then builds any
temporal window on demand, so it can be pickled into DataLoader workers cheaply. Ids are the
id of timestep 0 of a window (``<seq>;<%010d frame>`` for KITTI-360, a sample token for
nuScenes). ``LabelledFrames`` sees a source's labelled frames as one-image windows, independent of
its window and cameras (``labels.pool = "frames"``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch.utils.data import Dataset

from letsmap.data.augment import AugmentConfig, augment_window
from letsmap.data.batch import Sample
from letsmap.geometry.bev import BevSpec


class DatasetSource(ABC):
    """One dataset on disk, seen as temporal windows keyed by the id of their first frame.

    ``augmentation`` is what training windows get (the dataset config's ``augment``); sources
    without one are never augmented.
    """

    augmentation: AugmentConfig | None = None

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

    def unlabelled_window(self, sample_id: str) -> Sample:
        """The window at ``sample_id`` with its images, cameras and poses only: no BEV label, FV mask, visibility
        or depth read (what ``letsmap labels select`` encodes before anything is annotated)."""
        raise ValueError(
            f"{type(self).__name__} cannot read a window without its labels, which a label strategy that reads "
            "features needs: choose one that does not (random, spread)"
        )

    def bev_extent(self) -> BevSpec | None:
        """Where the BEV labels of ``window`` lie in camera 0's frame; None without labels (or unknown)."""
        return None

    def labelled_frames(self, split: str) -> list[str]:
        """Ids of every labelled frame of ``split`` whose camera 0 image exists, whatever the window and cameras."""
        raise ValueError(f"{type(self).__name__} cannot read single labelled frames: set labels.pool = 'windows'")

    def frame(self, sample_id: str) -> Sample:
        """The labelled frame ``sample_id`` as a window of one image: camera 0 at t0 (T = C = 1)."""
        raise ValueError(f"{type(self).__name__} cannot read single labelled frames: set labels.pool = 'windows'")


class LabelledFrames(DatasetSource):
    """A source's labelled frames as one-image windows (camera 0 at t0), so that label sets and validation
    frames drawn from it depend on the labelled frames of the split only, not on the window or cameras."""

    def __init__(self, source: DatasetSource) -> None:
        self.source = source
        self.augmentation = source.augmentation

    def ids(self, split: str) -> list[str]:
        return self.source.labelled_frames(split)

    def labelled_ids(self, split: str) -> list[str]:
        return self.source.labelled_frames(split)

    def group(self, sample_id: str) -> str:
        return self.source.group(sample_id)

    def fixed_split(self, name: str) -> list[str]:
        return self.source.fixed_split(name)

    def window(self, sample_id: str) -> Sample:
        return self.source.frame(sample_id)

    def bev_extent(self) -> BevSpec | None:
        return self.source.bev_extent()


class WindowDataset(Dataset[Sample]):
    """Map-style dataset of the windows of ``ids``; wrap it in a DataLoader with ``collate``.

    With ``augment_seed`` (training) each window gets the source's augmentation, drawn from a
    generator seeded by ``(augment_seed, index)``: the same in any worker and after a resume.
    """

    def __init__(self, source: DatasetSource, ids: list[str], augment_seed: int | None = None) -> None:
        self.source = source
        self.ids = list(ids)
        augmentation = source.augmentation
        self.augmentation = augmentation if augment_seed is not None and augmentation and augmentation.active else None
        self.augment_seed = augment_seed

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: int) -> Sample:
        sample = self.source.window(self.ids[index])
        if self.augmentation is None:
            return sample
        generator = torch.Generator().manual_seed(self.augment_seed * 1_000_003 + index)
        return augment_window(sample, self.augmentation, generator)
