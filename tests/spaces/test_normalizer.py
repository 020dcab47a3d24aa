"""The per-embodiment normaliser: modes, masks, per-embodiment stats, safetensors, errors."""

import math

import hypothesis.strategies as st
import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis.extra.numpy import arrays
from safetensors.torch import save_file
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from ttp_rl.keys import EMBODIMENT_KEY, STATE_KEY
from ttp_rl.spaces import NORMALIZER_MODES, Normalizer, get_embodiment


@st.composite
def fit_cases(draw):
    n = draw(st.integers(1, 40))
    d = draw(st.integers(1, 6))
    x = draw(arrays(np.float64, (n, d), elements=st.floats(-1e3, 1e3, allow_nan=False)))
    ids = draw(arrays(np.int64, (n,), elements=st.integers(0, 2)))
    mask = draw(arrays(np.bool_, (n, d)))
    mode = draw(st.sampled_from(NORMALIZER_MODES))
    return torch.from_numpy(x), torch.from_numpy(ids), torch.from_numpy(mask), mode


@given(fit_cases())
def test_round_trip_and_unmasked_dims_untouched(case):
    x, ids, mask, mode = case
    norm = Normalizer.fit(x, mask=mask, embodiment_ids=ids, mode=mode)
    y = norm.normalize(x, ids)
    assert torch.isfinite(y).all()
    back = norm.denormalize(y, ids)
    tol = 1e-9 * (1 + x.abs().max())
    assert torch.allclose(back, x, rtol=0, atol=float(tol))
    untouched = ~norm.mask[ids]  # [N, D]: dims the embodiment never had data on
    assert torch.equal(y[untouched], x[untouched])
    assert torch.equal(back[untouched], x[untouched])
    # dims with data are exactly the ones normalised
    for e in ids.unique().tolist():
        assert torch.equal(norm.mask[e], mask[ids == e].any(0))


def test_quantile_maps_q01_q99_to_minus_one_one():
    torch.manual_seed(0)
    x = torch.randn(2000, 5) * torch.tensor([1.0, 10.0, 0.1, 3.0, 100.0]) + 7.0
    norm = Normalizer.fit(x, mode="quantile")
    q = torch.quantile(x, torch.tensor([0.01, 0.99]), dim=0)  # [2, 5]
    assert torch.allclose(norm.normalize(q), torch.tensor([[-1.0] * 5, [1.0] * 5]), atol=1e-5)
    # not clipped: the extremes of the data lie outside [-1, 1]
    y = norm.normalize(x)
    assert bool((y.amax(0) > 1).all()) and bool((y.amin(0) < -1).all())


def test_quantile_matches_torch_quantile_with_masks():
    torch.manual_seed(1)
    x = torch.randn(301, 4, dtype=torch.float64)
    mask = torch.rand(301, 4) > 0.3
    norm = Normalizer.fit(x, mask=mask, mode="quantile", quantiles=(0.05, 0.9))
    for d in range(4):
        col = x[mask[:, d], d]
        lo, hi = torch.quantile(col, torch.tensor([0.05, 0.9], dtype=torch.float64))
        assert math.isclose(float(norm.offset[0, d]), float((lo + hi) / 2), rel_tol=1e-6)
        assert math.isclose(float(norm.scale[0, d]), float((hi - lo) / 2), rel_tol=1e-6)


def test_mean_std_and_min_max():
    torch.manual_seed(2)
    x = torch.randn(500, 3, dtype=torch.float64) * 4 + 2
    y = Normalizer.fit(x, mode="mean_std").normalize(x)
    assert torch.allclose(y.mean(0), torch.zeros(3, dtype=y.dtype), atol=1e-6)
    assert torch.allclose(y.std(0, unbiased=False), torch.ones(3, dtype=y.dtype), atol=1e-6)
    y = Normalizer.fit(x, mode="min_max").normalize(x)
    assert torch.allclose(y.amin(0), -torch.ones(3, dtype=y.dtype), atol=1e-6)
    assert torch.allclose(y.amax(0), torch.ones(3, dtype=y.dtype), atol=1e-6)


@pytest.mark.parametrize("mode", NORMALIZER_MODES)
def test_constant_dim_does_not_blow_up(mode):
    x = torch.randn(50, 3)
    x[:, 1] = 0.25
    norm = Normalizer.fit(x, mode=mode, eps=1e-6)
    y = norm.normalize(x)
    assert torch.isfinite(y).all()
    assert torch.equal(y[:, 1], torch.zeros(50))
    assert torch.equal(norm.denormalize(y)[:, 1], x[:, 1])
    assert float(norm.scale[0, 1]) == 1.0  # documented: only centred


def test_per_embodiment_statistics_are_used():
    torch.manual_seed(3)
    a = torch.randn(400, 4)
    b = torch.randn(300, 4) * 50 - 20
    x = torch.cat([a, b])
    ids = torch.cat([torch.zeros(400, dtype=torch.long), torch.full((300,), 2)])
    norm = Normalizer.fit(x, embodiment_ids=ids, mode="mean_std")
    assert norm.fitted.tolist() == [True, False, True]
    only_a = Normalizer.fit(a, mode="mean_std")
    only_b = Normalizer.fit(b, mode="mean_std")
    mixed = torch.stack([a[0], b[0], a[1]])
    out = norm.normalize(mixed, torch.tensor([0, 2, 0]))
    assert torch.allclose(out[0], only_a.normalize(a[0]), atol=1e-6)
    assert torch.allclose(out[1], only_b.normalize(b[0]), atol=1e-6)
    assert torch.allclose(out[2], only_a.normalize(a[1]), atol=1e-6)
    assert torch.equal(norm.normalize(b[:2], 2), norm.normalize(b[:2], torch.tensor([2, 2])))


def test_chunk_axis_shares_the_batch_row():
    emb = get_embodiment("franka_gripper")
    x = emb.to_unified(torch.randn(100, emb.native_dim))  # [100, 200]
    norm = Normalizer.fit(x, mask=emb.action_mask(), embodiment_ids=None, num_embodiments=1)
    chunk = x[:12].reshape(3, 4, 200)  # [B=3, K=4, 200]
    ids = torch.zeros(3, dtype=torch.long)
    y = norm.normalize(chunk, ids)
    assert torch.equal(
        y.reshape(12, 200), norm.normalize(x[:12], torch.zeros(12, dtype=torch.long))
    )
    assert torch.equal(y[..., ~emb.action_mask()], chunk[..., ~emb.action_mask()])


def test_low_precision_input_keeps_dtype():
    x = torch.randn(64, 8)
    norm = Normalizer.fit(x)
    y = norm.normalize(x.to(torch.bfloat16))
    assert y.dtype == torch.bfloat16


def test_safetensors_round_trip(tmp_path):
    torch.manual_seed(4)
    x = torch.randn(200, 6)
    ids = torch.randint(0, 3, (200,))
    mask = torch.tensor([True, True, False, True, True, True])
    norm = Normalizer.fit(x, mask=mask, embodiment_ids=ids, num_embodiments=4, mode="min_max")
    norm.to_safetensors(tmp_path / "stats.safetensors")
    save_file(norm.state_dict(), str(tmp_path / "raw.safetensors"))
    for name in ("stats.safetensors", "raw.safetensors"):
        loaded = Normalizer.from_safetensors(tmp_path / name)
        assert loaded.mode == "min_max" and loaded.num_embodiments == 4 and loaded.dim == 6
        for k, v in norm.state_dict().items():
            assert torch.equal(loaded.state_dict()[k], v), k
        assert torch.equal(loaded.normalize(x, ids), norm.normalize(x, ids))
    fresh = Normalizer(num_embodiments=4, dim=6)
    fresh.load_state_dict(norm.state_dict())
    assert fresh.mode == "min_max"


def test_inside_tensordict_module():
    emb = get_embodiment("libero")
    x = emb.to_unified(torch.randn(50, emb.native_dim))
    ids = torch.full((50,), 5)
    norm = Normalizer.fit(x, mask=emb.state_mask(), embodiment_ids=ids, mode="quantile")
    module = TensorDictModule(norm, in_keys=[STATE_KEY, EMBODIMENT_KEY], out_keys=[STATE_KEY])
    td = TensorDict({STATE_KEY: x[:4], EMBODIMENT_KEY: ids[:4]}, batch_size=[4])
    out = module(td.clone())
    assert torch.equal(out[STATE_KEY], norm.normalize(x[:4], ids[:4]))


# -- errors ------------------------------------------------------------------------------------
def test_missing_stats_names_the_id():
    x = torch.randn(20, 3)
    ids = torch.tensor([0] * 10 + [2] * 10)
    norm = Normalizer.fit(x, embodiment_ids=ids)
    with pytest.raises(
        KeyError, match=r"no fitted statistics for embodiment id\(s\) \[1\]; fitted ids: \[0, 2\]"
    ):
        norm.normalize(x[:2], torch.tensor([0, 1]))
    with pytest.raises(KeyError, match=r"embodiment id\(s\) \[1\]"):
        norm.denormalize(x[:2], 1)
    with pytest.raises(ValueError, match=r"id\(s\) \[7\] out of range \[0, 3\)"):
        norm.normalize(x[:1], torch.tensor([7]))
    with pytest.raises(ValueError, match="has 3 embodiments: pass embodiment_id"):
        norm.normalize(x)


def test_bad_inputs():
    norm = Normalizer.fit(torch.randn(10, 4))
    with pytest.raises(
        ValueError, match=r"float tensor \[\*B, \.\.\., 4\], got torch.float32 \[2, 5\]"
    ):
        norm.normalize(torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"got torch.int64 \[2, 4\]"):
        norm.normalize(torch.zeros(2, 4, dtype=torch.long))
    with pytest.raises(
        ValueError, match=r"embodiment_id must be long \[\*B\].*torch.int64 \[3\], x \[2, 4\]"
    ):
        norm.normalize(torch.zeros(2, 4), torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match=r"unknown normaliser mode 'zscore'"):
        Normalizer.fit(torch.randn(10, 4), mode="zscore")
    bad = torch.randn(10, 4)
    bad[3, 2] = float("nan")
    with pytest.raises(
        ValueError, match=r"non-finite value nan at sample 3 \(embodiment id 0\), dim 2"
    ):
        Normalizer.fit(bad)
    masked = torch.ones(4, dtype=torch.bool)
    masked[2] = False
    assert Normalizer.fit(bad, mask=masked).mask.tolist() == [[True, True, False, True]]
    with pytest.raises(ValueError, match=r"mask must be bool \[4\] or \[10, 4\]"):
        Normalizer.fit(torch.randn(10, 4), mask=torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"embodiment_ids must be long \[10\]"):
        Normalizer.fit(torch.randn(10, 4), embodiment_ids=torch.zeros(10, dtype=torch.int32))


def test_from_safetensors_rejects_other_files(tmp_path):
    save_file({"weight": torch.zeros(2)}, str(tmp_path / "w.safetensors"))
    with pytest.raises(
        KeyError, match=r"w.safetensors' is not a Normalizer file: missing tensors \['offset'"
    ):
        Normalizer.from_safetensors(tmp_path / "w.safetensors")
