"""The key table: torchrl's keys reused, ours documented and validated."""

import pytest
import torch
from tensordict import NonTensorData, TensorDict
from torchrl.data import vla

from ttp_rl import keys


def _sample(batch=(3,), K=4, L=2):
    td = TensorDict(
        {
            keys.IMAGE_KEY: torch.zeros(*batch, 1, 3, 8, 8, dtype=torch.uint8),
            keys.STATE_KEY: torch.zeros(*batch, 200),
            keys.STATE_MASK_KEY: torch.ones(*batch, 200, dtype=torch.bool),
            keys.TACTILE_KEY: torch.rand(*batch, 2, 351),
            keys.TACTILE_AVAILABLE_KEY: torch.ones(*batch, 2, dtype=torch.bool),
            keys.TACTILE_HISTORY_KEY: torch.rand(*batch, L, 2, 351),
            keys.TACTILE_HISTORY_IS_PAD_KEY: torch.zeros(*batch, L, dtype=torch.bool),
            keys.ACTION_CHUNK_KEY: torch.randn(*batch, K, 200),
            keys.ACTION_MASK_KEY: torch.ones(*batch, 200, dtype=torch.bool),
            keys.ACTION_IS_PAD_KEY: torch.zeros(*batch, K, dtype=torch.bool),
            keys.TACTILE_CHUNK_KEY: torch.rand(*batch, K, 2, 351),
            keys.EMBODIMENT_KEY: torch.zeros(*batch, dtype=torch.long),
        },
        batch_size=batch,
    )
    td[keys.INSTRUCTION_KEY] = NonTensorData("grasp the red box", batch_size=batch)
    return td


def test_reuses_torchrl_schema():
    assert keys.IMAGE_KEY == vla.IMAGE_KEY
    assert keys.STATE_KEY == vla.STATE_KEY
    assert keys.INSTRUCTION_KEY == vla.INSTRUCTION_KEY
    assert keys.ACTION_CHUNK_KEY == vla.ACTION_CHUNK_KEY
    assert keys.ACTION_IS_PAD_KEY == vla.ACTION_IS_PAD_KEY


def test_keys_are_unique():
    table = {name: getattr(keys, name) for name in keys.__all__ if name.endswith("_KEY")}
    values = list(table.values())
    assert len(values) == len(set(values)), table


@pytest.mark.parametrize("batch", [(3,), (2, 5)])
def test_valid_sample_passes(batch):
    assert keys.validate_ttp_tensordict(_sample(batch)) == []


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        (keys.TACTILE_KEY, torch.rand(3, 2, 350), "tactile.*351"),
        (keys.TACTILE_HISTORY_KEY, torch.full((3, 2, 2, 351), float("nan")), "non-finite"),
        (keys.STATE_KEY, torch.zeros(3, 199), "state.*200"),
        (keys.TACTILE_CHUNK_KEY, torch.rand(3, 5, 2, 351), "chunk lengths K disagree"),
        (keys.TACTILE_KEY, torch.full((3, 2, 351), 1.5), r"outside \[0, 1\]"),
    ],
)
def test_bad_sample_names_the_key(key, value, match):
    td = _sample()
    td.set(key, value)
    with pytest.raises(ValueError, match=match):
        keys.validate_ttp_tensordict(td)


def test_missing_required_keys_reported():
    td = _sample()
    del td[keys.ACTION_CHUNK_KEY]
    issues = keys.validate_ttp_tensordict(td, raise_on_error=False)
    assert any("missing action chunk" in i for i in issues)


def test_proxy_tactile_may_leave_the_unit_range():
    td = _sample()
    td.set(keys.TACTILE_KEY, torch.full((3, 2, 351), -0.5))
    assert keys.validate_ttp_tensordict(td, tactile_in_unit_range=False) == []
