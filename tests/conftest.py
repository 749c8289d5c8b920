"""Shared test settings: quiet, single-threaded torch, no stray run directories."""

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True, scope="session")
def _torch_threads():
    # Tests run on 2 cores next to each other; one thread each keeps them predictable.
    import torch

    torch.set_num_threads(1)
    yield
