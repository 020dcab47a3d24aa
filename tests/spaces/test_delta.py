"""Delta actions: exact round trip, only the shared dims change, holding still is zero."""

import pytest
import torch
from tensordict import TensorDict

from ttp_rl import keys
from ttp_rl.spaces import Normalizer
from ttp_rl.spaces.delta import StateActionTransform, delta_dims, from_delta, to_delta


def test_round_trip_and_dims():
    g = torch.Generator().manual_seed(0)
    state, chunk = torch.randn(3, 200, generator=g), torch.randn(3, 5, 200, generator=g)
    amask = torch.zeros(3, 200, dtype=torch.bool)
    smask = torch.zeros(3, 200, dtype=torch.bool)
    amask[:, :10], smask[:, 5:20] = True, True
    dims = delta_dims(amask, smask)
    assert dims[0].nonzero().flatten().tolist() == list(range(5, 10))
    d = to_delta(chunk, state, dims)
    assert torch.equal(d[..., :5], chunk[..., :5]) and torch.equal(d[..., 10:], chunk[..., 10:])
    assert torch.allclose(from_delta(d, state, dims), chunk)
    hold = state[:, None].expand(3, 5, 200)
    assert torch.all(to_delta(hold, state, dims)[..., 5:10] == 0)


def test_transform_restores_absolute_raw_chunk():
    g = torch.Generator().manual_seed(1)
    b = 6
    td = TensorDict({keys.STATE_KEY: torch.randn(b, 200, generator=g),
                     keys.ACTION_CHUNK_KEY: torch.randn(b, 4, 200, generator=g),
                     keys.ACTION_MASK_KEY: torch.ones(b, 200, dtype=torch.bool),
                     keys.STATE_MASK_KEY: torch.ones(b, 200, dtype=torch.bool),
                     keys.EMBODIMENT_KEY: torch.zeros(b, dtype=torch.long)}, batch_size=[b])
    raw = td.clone()
    norm_s = Normalizer.fit(raw[keys.STATE_KEY], num_embodiments=1, mode="mean_std")
    norm_a = Normalizer.fit(raw[keys.ACTION_CHUNK_KEY].flatten(0, 1), num_embodiments=1)
    tr = StateActionTransform(state_normalizer=norm_s, action_normalizer=norm_a, delta=True)
    out = tr(td)
    back = tr.restore_chunk(out[keys.ACTION_CHUNK_KEY], state_raw=raw[keys.STATE_KEY],
                            embodiment_id=raw[keys.EMBODIMENT_KEY],
                            dims=torch.ones(b, 200, dtype=torch.bool))
    assert torch.allclose(back, raw[keys.ACTION_CHUNK_KEY], atol=1e-5)


def test_shape_errors():
    with pytest.raises(ValueError, match="same shape"):
        delta_dims(torch.ones(2, 200, dtype=torch.bool), torch.ones(3, 200, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"\[\*B, K, D\]"):
        to_delta(torch.zeros(2, 4, 200), torch.zeros(3, 200), torch.ones(3, 200, dtype=torch.bool))
