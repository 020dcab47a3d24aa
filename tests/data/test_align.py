"""align_streams: nearest/linear resampling onto the egocentric timeline, never extrapolating."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ttp_rl.data.align import align_streams, all_valid


def test_desktask_multi_rate_streams_onto_ego_timeline():
    # ego camera at 30 Hz (the reference), tactile at 100 Hz, hand state at 60 Hz with jitter,
    # a side camera's frame index at 15 Hz, a binary contact flag at 100 Hz
    ref = torch.arange(0, 60) / 30.0 + 0.003
    t_tac = torch.arange(0, 250) / 100.0
    tac = torch.stack([torch.sin(t_tac), torch.cos(t_tac)], -1)  # [N, 2], smooth
    t_hand = torch.arange(0, 130) / 60.0 + 0.001 * torch.sin(torch.arange(130.0))
    hand = 3.0 * t_hand[:, None] + torch.tensor([1.0, -2.0])  # linear in time: exact under linear
    t_side = torch.arange(0, 40) / 15.0
    side = torch.arange(40)
    contact = (t_tac > 1.0)
    out = align_streams(
        ref,
        {"tactile": (t_tac, tac), "hand": (t_hand, hand), "side": (t_side, side), "contact": (t_tac, contact)},
        max_gap={"tactile": 0.02, "hand": 0.03, "side": 1 / 30 + 1e-9, "contact": 0.006},
    )
    assert set(out) == {"tactile", "hand", "side", "contact"}
    assert all(v.values.shape[0] == 60 and v.valid.all() for v in out.values())
    torch.testing.assert_close(out["hand"].values, 3.0 * ref.double()[:, None].float() + torch.tensor([1.0, -2.0]), atol=1e-5, rtol=0)
    want_tac = torch.stack([torch.sin(ref), torch.cos(ref)], -1)
    torch.testing.assert_close(out["tactile"].values, want_tac, atol=2e-4, rtol=0)
    assert out["side"].values.dtype == torch.int64
    assert out["side"].values.tolist() == torch.round(ref * 15).long().tolist()
    assert out["contact"].values.dtype == torch.bool
    assert out["contact"].values.tolist() == (torch.round(ref * 100) / 100 > 1.0).tolist()  # nearest 100 Hz sample
    assert all_valid(out).all()


def test_outside_range_and_gaps_are_invalid_never_extrapolated():
    ts = torch.tensor([1.0, 2.0, 3.0, 10.0, 11.0])
    vals = torch.tensor([[1.0], [2.0], [3.0], [10.0], [11.0]])
    ref = torch.tensor([0.5, 1.0, 2.5, 3.0, 5.0, 10.5, 11.0, 12.0])
    lin = align_streams(ref, {"x": (ts, vals)}, method="linear", max_gap=1.5)["x"]
    assert lin.valid.tolist() == [False, True, True, True, False, True, True, False]
    assert torch.isnan(lin.values[~lin.valid]).all()
    torch.testing.assert_close(lin.values[lin.valid, 0], torch.tensor([1.0, 2.5, 3.0, 10.5, 11.0]))
    near = align_streams(ref, {"x": (ts, vals)}, method="nearest", max_gap=1.0)["x"]
    assert near.valid.tolist() == [False, True, True, True, False, True, True, False]
    near_inf = align_streams(ref, {"x": (ts, vals)}, method="nearest")["x"]
    assert near_inf.valid.tolist() == [False, True, True, True, True, True, True, False]
    assert near_inf.values[4, 0] == 3.0
    ints = align_streams(ref, {"i": (ts, torch.arange(5))}, max_gap=0.1)["i"]
    assert ints.values[~ints.valid].eq(0).all()


def test_numpy_inputs_and_per_stream_methods():
    ref = np.array([0.0, 0.25, 0.5])
    out = align_streams(ref, {"a": (np.array([0.0, 0.5]), np.array([[0.0, 2.0], [1.0, 4.0]], np.float32))},
                        method={"a": "nearest"})
    assert out["a"].values.dtype == torch.float32
    assert out["a"].values.tolist() == [[0.0, 2.0], [0.0, 2.0], [1.0, 4.0]]  # ties go to the earlier sample


@pytest.mark.parametrize(
    "streams, kwargs, match",
    [
        ({"a": ([0.0, 0.0, 1.0], [1.0, 2.0, 3.0])}, {}, r"stream 'a': timestamps must be strictly increasing; index 1"),
        ({"a": ([0.0, float("nan")], [1.0, 2.0])}, {}, r"stream 'a': timestamp 1 is not finite"),
        ({"a": ([0.0, 1.0], [1.0, 2.0, 3.0])}, {}, r"stream 'a': 2 timestamps but values of shape \[3\]"),
        ({"a": ([0.0, 1.0], [1, 2])}, {"method": "linear"}, r"stream 'a': linear interpolation needs float"),
        ({"a": ([0.0, 1.0], [1.0, 2.0])}, {"method": "cubic"}, r"unknown method 'cubic'"),
        ({"a": ([0.0, 1.0], [1.0, 2.0])}, {"max_gap": -1.0}, r"max_gap must be >= 0"),
    ],
)
def test_bad_streams_are_named(streams, kwargs, match):
    streams = {k: (torch.tensor(t), torch.tensor(v)) for k, (t, v) in streams.items()}
    with pytest.raises(ValueError, match=match):
        align_streams(torch.tensor([0.0, 0.5]), streams, **kwargs)


@given(
    st.lists(st.floats(0.001, 1.0), min_size=2, max_size=30),
    st.lists(st.floats(-1.0, 20.0), min_size=1, max_size=30),
)
def test_linear_reproduces_a_linear_signal_and_stays_in_range(steps, refs):
    ts = torch.tensor(np.cumsum(steps), dtype=torch.float64)
    vals = 2.0 * ts - 1.0
    ref = torch.tensor(sorted(refs), dtype=torch.float64)
    out = align_streams(ref, {"x": (ts, vals)})["x"]
    inside = (ref >= ts[0]) & (ref <= ts[-1])
    assert torch.equal(out.valid, inside)
    torch.testing.assert_close(out.values[inside], 2.0 * ref[inside] - 1.0)
