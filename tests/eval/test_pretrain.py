"""ttp_rl.eval.pretrain: the scored forecast is the element-wise median of N samples.

A stand-in policy returns a known sample per call (the evaluation calls the policy N times per
batch), so every metric has a hand-computed value."""

import pytest
import torch
from torch import nn

from ttp_rl import keys
from ttp_rl.eval.pretrain import evaluate_pretraining
from ttp_rl.hand import make_hand_model
from ttp_rl.spaces.action import slot

B = 4
#: per call: wrist x offset (m) of the action sample and the constant touch it predicts
OFFSETS = (0.1, -0.05, 0.0)
TOUCH = (0.9, 0.1, 0.2)


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    from ttp_rl.data.samples import TactileChunkDataset, make_dataloader
    from ttp_rl.data.synthetic import generate_dataset

    root = generate_dataset(tmp_path_factory.mktemp("data") / "syn", episodes=3, seed=5, workers=1)
    ds = TactileChunkDataset(root, chunk=8, history=2, stride=2, split="train", val_fraction=0.0)
    return next(iter(make_dataloader(ds, batch_size=B, shuffle=False)))


class _Replicates(nn.Module):
    """Its r-th call writes the true chunk shifted by OFFSETS[r] in x and the constant touch
    TOUCH[r]."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def forward(self, td):
        r = self.calls % len(OFFSETS)
        self.calls += 1
        sample = td.get(keys.ACTION_CHUNK_KEY).clone()  # [B, K, 200]
        sample[..., slot("eef_position").start] += OFFSETS[r]
        td.set(keys.ACTION_SAMPLE_KEY, sample)
        tac = td.get(keys.TACTILE_CHUNK_KEY)  # [B, K, hands, 351]
        td.set(keys.TACTILE_SAMPLE_KEY, torch.full_like(tac, TOUCH[r]))
        return td


def _touch_error(batch, value: float) -> float:
    true = batch.get(keys.TACTILE_CHUNK_KEY)
    valid = (~batch.get(keys.ACTION_IS_PAD_KEY))[:, :, None] & \
        batch.get(keys.TACTILE_AVAILABLE_KEY)[:, None, :]  # [B, K, hands]
    return float((value - true).abs().mean(-1)[valid].mean())


@pytest.mark.parametrize("n", [1, 3])
def test_median_of_samples_is_scored(batch, n):
    hands = {"right": make_hand_model("right")}
    m = evaluate_pretraining(policy=_Replicates(), batches=[batch], state_normalizer=None,
                             action_normalizer=None, hands=hands, num_samples=n)
    # median of (0.1, -0.05, 0.0) m is 0: the wrist shift moves all 21 keypoints alike
    assert m["mpjpe"] == pytest.approx(100.0 if n == 1 else 0.0, abs=1e-3)
    assert m["tactile_error"] == pytest.approx(_touch_error(batch, 0.9 if n == 1 else 0.2), rel=1e-5)
    assert m["tactile_error_one_sample"] == pytest.approx(_touch_error(batch, 0.9), rel=1e-5)


def test_num_samples_must_be_positive(batch):
    with pytest.raises(ValueError, match="num_samples"):
        evaluate_pretraining(policy=_Replicates(), batches=[batch], state_normalizer=None,
                             action_normalizer=None, hands={}, num_samples=0)
