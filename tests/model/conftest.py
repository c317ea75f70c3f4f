"""Fixtures of the model tests: the built-in registry and the street batch."""

from __future__ import annotations

import pytest
import torch

from letsmap.data.batch import Batch
from letsmap.plugin_manager import load_plugins
from letsmap.registry import Registry
from tests.model.scene import street_batch

# Tiny tensors gain nothing from intra-op threads, and on a shared 2-core machine the thread pool's
# spinning made these tests ~50x slower; one thread keeps them fast and their timing stable.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def registry() -> Registry:
    return load_plugins(autoload=False).registry


@pytest.fixture(scope="session")
def street() -> Batch:
    return street_batch()
