"""Fixtures of the objective tests."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """The micro models' small ops run faster and steadier on one thread of a shared machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
