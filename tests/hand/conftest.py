"""Fixtures shared by the hand tests: the shipped stand-in hand, loaded once per session."""

import pytest

from ttp_rl.hand import HandModel, load_standin_hand


@pytest.fixture(scope="session")
def right_params():
    return load_standin_hand("right")


@pytest.fixture(scope="session")
def left_params():
    return load_standin_hand("left")


@pytest.fixture(scope="session")
def flat_model(right_params):
    return HandModel(right_params, flat_hand_mean=True)
