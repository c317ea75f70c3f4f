"""The recipe tests run tiny models: one intra-op thread keeps them fast on a shared 2-core machine."""

import torch

# As in tests/model: with other processes on the 2 cores, the thread pool's spinning made tiny forwards
# ~20x slower (35 s instead of 1.5 s for one recipe); tiny tensors gain nothing from more threads.
torch.set_num_threads(1)
