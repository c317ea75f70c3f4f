"""Data contracts shared by every dataset plugin, the model and the engine."""

from letsmap.data.batch import Batch, Sample, collate

__all__ = ["Batch", "Sample", "collate"]
