"""torch's thread count is set for a block and given back (novelmap.threads)."""

from __future__ import annotations

import torch

from novelmap.threads import torch_threads


def test_torch_threads_sets_the_count_for_the_block_only():
    before = torch.get_num_threads()
    with torch_threads(2 if before == 1 else 1):
        assert torch.get_num_threads() == (2 if before == 1 else 1)
    assert torch.get_num_threads() == before
    with torch_threads(None):
        assert torch.get_num_threads() == before


def test_the_count_comes_back_when_the_block_raises():
    before = torch.get_num_threads()
    try:
        with torch_threads(before + 1):
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert torch.get_num_threads() == before
