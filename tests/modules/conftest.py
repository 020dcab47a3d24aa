"""Fixtures of the model tests: a micro config that runs in milliseconds."""

import pytest
import torch

from ttp_rl.modules import TTPConfig


def micro_config(**changes) -> TTPConfig:
    base = dict(width=32, expert_width=16, depth=2, heads=2, image_size=16, patch_size=8, chunk=4,
                history=3, max_text_len=24, mpg_projections=8)
    return TTPConfig.tiny(**{**base, **changes})


@pytest.fixture
def micro():
    return micro_config()


@pytest.fixture
def micro_factory():
    """``micro_factory(**changes)`` -> a micro config with changes."""
    return micro_config


@pytest.fixture(autouse=True)
def _one_thread():
    """The micro models' small ops run faster and steadier on one thread of a shared machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
