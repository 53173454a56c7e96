"""Shared fixtures: one tiny real dataset and one tiny encoder that many tests reuse."""

import pytest
import torch

# Keep the suite inside its budget on 2 cores.
torch.set_num_threads(1)


@pytest.fixture
def require_gpu():
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device")
