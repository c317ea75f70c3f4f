"""Every test starts from the same random state (torch, numpy, random): a test that draws unseeded values sees
the same draws on every run and in any order, so a tolerance a rare draw breaks fails every time, not once in a
while on CI."""

import random

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _same_random_state() -> None:
    torch.manual_seed(0)
    np.random.seed(0)
    random.seed(0)
