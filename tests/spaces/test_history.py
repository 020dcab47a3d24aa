"""Tests for ttp_rl.spaces.history (strided tactile history)."""

from __future__ import annotations

import pytest
import torch

from ttp_rl.keys import NUM_HANDS, NUM_TAXELS
from ttp_rl.spaces.history import history_indices, strided_history


def _episode(num_frames: int) -> torch.Tensor:
    # frame k holds the value k everywhere: [T, hands, 351]
    return (
        torch.arange(num_frames, dtype=torch.float32)
        .view(-1, 1, 1)
        .expand(num_frames, NUM_HANDS, NUM_TAXELS)
    )


def test_far_from_start_is_exact():
    frames = torch.rand(100, NUM_HANDS, NUM_TAXELS)
    length, stride = 4, 8
    t = torch.tensor([24, 50, 99])
    hist, pad = strided_history(frames, t, length=length, stride=stride)
    assert hist.shape == (3, length, NUM_HANDS, NUM_TAXELS)
    assert pad.shape == (3, length) and pad.dtype == torch.bool
    assert not pad.any()
    for n, tn in enumerate(t.tolist()):
        want = torch.stack([frames[tn - stride * (length - 1 - j)] for j in range(length)])
        torch.testing.assert_close(hist[n], want, rtol=0, atol=0)
    # the newest entry is o_t
    torch.testing.assert_close(hist[:, -1], frames[t], rtol=0, atol=0)


def test_episode_start_pads_with_first_frame_and_flags():
    frames = _episode(30)
    length, stride = 4, 8  # d(L-1) = 24
    t = torch.arange(0, 26)
    hist, pad = strided_history(frames, t, length=length, stride=stride)
    for tn in range(26):
        for j in range(length):
            src = tn - stride * (length - 1 - j)
            assert bool(pad[tn, j]) == (src < 0)
            assert float(hist[tn, j, 0, 0]) == (0.0 if src < 0 else float(src))
    # t < d(L-1): at least the oldest entry is padding; t >= d(L-1): none
    assert pad[: stride * (length - 1), 0].all()
    assert not pad[stride * (length - 1) :].any()
    # the newest entry is never padding
    assert not pad[:, -1].any()


def test_int_t_has_no_query_dim():
    frames = _episode(10)
    hist, pad = strided_history(frames, 5, length=4, stride=2)
    assert hist.shape == (4, NUM_HANDS, NUM_TAXELS)
    assert hist[:, 0, 0].tolist() == [0.0, 1.0, 3.0, 5.0]
    assert pad.tolist() == [True, False, False, False]


def test_flat_dataset_with_episode_starts():
    # three episodes of lengths 5, 12, 7 concatenated
    lengths = [5, 12, 7]
    starts = torch.tensor([0, 5, 17])
    frames = _episode(sum(lengths))
    ep = torch.tensor([0, 1, 1, 2, 2])
    t = torch.tensor([4, 5, 16, 18, 23])
    hist, pad = strided_history(frames, t, length=3, stride=4, episode_start=starts[ep])
    values = hist[..., 0, 0]
    assert values.tolist() == [
        [0.0, 0.0, 4.0],  # t=4 in ep0: 4-8 <0, 4-4=0 is real (index 0 = start, not pad)
        [5.0, 5.0, 5.0],  # first frame of ep1
        [8.0, 12.0, 16.0],  # deep in ep1: exact
        [17.0, 17.0, 18.0],  # ep2 start at 17
        [17.0, 19.0, 23.0],
    ]
    assert pad.tolist() == [
        [True, False, False],
        [True, True, False],
        [False, False, False],
        [True, True, False],
        [True, False, False],
    ]


def test_multi_dim_queries():
    frames = _episode(40)
    t = torch.tensor([[30, 31], [2, 39]])
    hist, pad = strided_history(frames, t, length=2, stride=5)
    assert hist.shape == (2, 2, 2, NUM_HANDS, NUM_TAXELS)
    assert hist[..., 0, 0].tolist() == [[[25.0, 30.0], [26.0, 31.0]], [[0.0, 2.0], [34.0, 39.0]]]
    assert pad.shape == (2, 2, 2)


def test_length_one_is_current_frame():
    frames = torch.rand(6, NUM_HANDS, NUM_TAXELS)
    hist, pad = strided_history(frames, torch.arange(6), length=1, stride=3)
    torch.testing.assert_close(hist[:, 0], frames, rtol=0, atol=0)
    assert not pad.any()


def test_history_indices_example():
    idx, pad = history_indices(torch.tensor([0, 9]), length=3, stride=4)
    assert idx.tolist() == [[0, 0, 0], [1, 5, 9]]
    assert pad.tolist() == [[True, True, False], [False, False, False]]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t": 10}, r"t must be < the number of frames 10, got t=10"),
        ({"t": torch.tensor([1, -1])}, r"t must be >= its episode_start"),
        ({"t": torch.tensor([3]), "episode_start": torch.tensor([4])}, r"episode_start=4"),
        ({"t": 3, "episode_start": -2}, r"episode_start must be >= 0, got -2"),
        ({"t": 3, "length": 0}, r"length must be an int >= 1, got 0"),
        ({"t": 3, "stride": 0}, r"stride must be an int >= 1, got 0"),
        (
            {"t": torch.tensor([1, 2]), "episode_start": torch.tensor([0, 0, 0])},
            r"does not broadcast",
        ),
    ],
)
def test_bad_input_raises(kwargs, match):
    frames = _episode(10)
    call = {"length": 4, "stride": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        strided_history(frames, **call)


def test_float_t_raises():
    with pytest.raises(TypeError, match=r"integer tensor"):
        strided_history(_episode(4), torch.tensor([1.0]), length=2, stride=1)
