"""Tests for the tactile proxy (ttp_rl.spaces.tactile_proxy)."""

from __future__ import annotations

import pytest
import torch

from ttp_rl.keys import HAND_NAMES
from ttp_rl.spaces.tactile_proxy import PROXY_HAND, tactile_proxy, tactile_proxy_hands


def test_proxy_is_padded_difference():
    s, a = torch.randn(4, 200), torch.randn(4, 200)
    proxy = tactile_proxy(s, a)
    assert proxy.shape == (4, 351)
    torch.testing.assert_close(proxy[:, :200], s - a, rtol=0, atol=0)
    assert not proxy[:, 200:].any()
    tactile, available = tactile_proxy_hands(s, a)
    assert tactile.shape == (4, 2, 351) and available.shape == (4, 2)
    assert HAND_NAMES.index(PROXY_HAND) == 1  # the right hand
    torch.testing.assert_close(tactile[:, 1], proxy, rtol=0, atol=0)
    assert not tactile[:, 0].any()
    assert available[:, 1].all() and not available[:, 0].any()


@pytest.mark.parametrize(
    ("s", "a", "match"),
    [
        (
            torch.zeros(4, 199),
            torch.zeros(4, 200),
            r"state: expected shape \[\*B, 200\], got \[4, 199\]",
        ),
        (torch.zeros(4, 200), torch.zeros(3, 200), r"prev_action shape \[3, 200\] differs"),
        (torch.zeros(200), torch.full((200,), float("nan")), r"prev_action: non-finite value nan"),
    ],
)
def test_proxy_bad_input(s, a, match):
    with pytest.raises(ValueError, match=match):
        tactile_proxy(s, a)
