"""``ugg.torch_threads``: the count for one block, the caller's count back after it, and None leaving it alone."""

from __future__ import annotations

import pytest
import torch

from ugg.torch_threads import torch_threads


def test_the_block_runs_on_the_count_and_the_callers_count_comes_back_even_after_an_error():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(RuntimeError), torch_threads(1):
            assert torch.get_num_threads() == 1
            raise RuntimeError("inside the block")
        assert torch.get_num_threads() == 2
        with torch_threads(None):
            assert torch.get_num_threads() == 2
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
