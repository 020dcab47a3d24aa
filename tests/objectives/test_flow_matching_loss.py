"""FlowMatchingLoss: hand computation, masks, injected noise/time, keys."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from ttp_rl import keys
from ttp_rl.modules import TTPConfig, make_fake_batch, make_ttp_policy
from ttp_rl.objectives import FlowMatchingLoss, sample_flow_time, tactile_to_flow

CFG = TTPConfig.tiny(width=32, expert_width=16, depth=2, heads=2, image_size=16, patch_size=8,
                     chunk=4, history=3, max_text_len=24, mpg_projections=8)


def _batch(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    td = make_fake_batch(CFG, b, generator=g)
    td.set(keys.ACTION_NOISE_KEY, torch.randn(b, CFG.chunk, 200, generator=g))
    td.set(keys.ACTION_FLOW_TIME_KEY, torch.rand(b, generator=g))
    td.set(keys.TACTILE_NOISE_KEY, torch.randn(b, CFG.chunk, 2, 351, generator=g))
    td.set(keys.TACTILE_FLOW_TIME_KEY, torch.rand(b, generator=g))
    return td


@pytest.mark.parametrize("residual", [True, False])
def test_loss_equals_hand_computation_with_injected_noise_and_time(residual):
    torch.manual_seed(0)
    policy = make_ttp_policy(CFG.replace(tactile_residual=residual))
    td = _batch()
    lam_a, lam_t = 0.7, 1.3

    x1, x0, tau = (td.get(k) for k in (keys.ACTION_CHUNK_KEY, keys.ACTION_NOISE_KEY,
                                       keys.ACTION_FLOW_TIME_KEY))
    o = td.get(keys.TACTILE_CHUNK_KEY)  # [B, K, hands, 351] in [0, 1]
    last = td.get(keys.TACTILE_HISTORY_KEY)[:, -1]  # o_t, [B, hands, 351]
    y1 = 2 * (o - last[:, None]) if residual else 2 * o - 1
    y0, sig = td.get(keys.TACTILE_NOISE_KEY), td.get(keys.TACTILE_FLOW_TIME_KEY)
    hand = td.clone()
    hand.set(keys.ACTION_NOISY_KEY, (1 - tau[:, None, None]) * x0 + tau[:, None, None] * x1)
    hand.set(keys.TACTILE_NOISY_KEY,
             (1 - sig[:, None, None, None]) * y0 + sig[:, None, None, None] * y1)
    torch.manual_seed(0)  # nothing random in the velocity except MPG's directions
    hand = policy.velocity_module(hand)
    v, w = hand.get(keys.ACTION_VELOCITY_KEY), hand.get(keys.TACTILE_VELOCITY_KEY)
    valid = ~td.get(keys.ACTION_IS_PAD_KEY)
    m_act = valid[..., None] & td.get(keys.ACTION_MASK_KEY)[:, None]
    m_tac = (valid[..., None] & td.get(keys.TACTILE_AVAILABLE_KEY)[:, None])[..., None].expand_as(w)
    mse_a = ((v - (x1 - x0)) ** 2)[m_act].mean()
    mse_t = ((w - (y1 - y0)) ** 2)[m_tac].mean()
    torch.manual_seed(0)  # the same MPG directions inside the loss's velocity call
    loss = FlowMatchingLoss(policy, lambda_act=lam_a, lambda_tac=lam_t)
    assert loss.tactile_residual == residual  # read from the policy's velocity module
    out = loss(td.clone())
    torch.testing.assert_close(out["loss_action"], lam_a * mse_a)
    torch.testing.assert_close(out["loss_tactile"], lam_t * mse_t)
    torch.testing.assert_close(out["mse_action"], mse_a)
    assert not any(k.startswith("loss") for k in out.keys() if k not in ("loss_action", "loss_tactile"))
    # "clean": the squared error of the clean chunk the velocity implies, x_tau + (1 - tau) w
    y_tau = hand.get(keys.TACTILE_NOISY_KEY)
    y1_hat = y_tau + (1 - sig[:, None, None, None]) * w
    torch.manual_seed(0)
    clean = FlowMatchingLoss(policy, lambda_act=lam_a, lambda_tac=lam_t,
                             tactile_weighting="clean")(td.clone())
    torch.testing.assert_close(clean["loss_tactile"], lam_t * ((y1_hat - y1) ** 2)[m_tac].mean())
    torch.testing.assert_close(clean["loss_action"], lam_a * mse_a)  # the action's is unchanged
    with pytest.raises(ValueError, match="tactile_weighting must be 'velocity' or 'clean'"):
        FlowMatchingLoss(policy, tactile_weighting="x0")


class _TrueVelocity(torch.nn.Module):
    """The exact velocity field of the injected pair: u = x1 - x0 (in flow space for touch)."""

    def forward(self, x1, x0, y1, y0):
        return x1 - x0, tactile_to_flow(y1) - y0


def _oracle():
    return TensorDictModule(
        _TrueVelocity(),
        in_keys=[keys.ACTION_CHUNK_KEY, keys.ACTION_NOISE_KEY, keys.TACTILE_CHUNK_KEY,
                 keys.TACTILE_NOISE_KEY],
        out_keys=[keys.ACTION_VELOCITY_KEY, keys.TACTILE_VELOCITY_KEY])


def test_zero_loss_for_the_true_velocity():
    loss = FlowMatchingLoss(_oracle())
    assert loss.predict_tactile
    out = loss(_batch())
    assert out["loss_action"] == 0 and out["loss_tactile"] == 0
    # noise and time are drawn when absent; the loss writes them for the actor to read
    td = make_fake_batch(CFG, 2)
    out = loss(td)
    assert out["loss_action"] == 0 and out["loss_tactile"] == 0


def test_masks_exclude_huge_padded_targets():
    torch.manual_seed(0)
    policy = make_ttp_policy(CFG, check_finite=False)
    loss = FlowMatchingLoss(policy)
    td = _batch()
    pad = td.get(keys.ACTION_IS_PAD_KEY)
    avail = td.get(keys.TACTILE_AVAILABLE_KEY)
    assert pad.any() and (~avail).any()
    torch.manual_seed(1)
    ref = loss(td.clone())
    huge = td.clone()
    a = huge.get(keys.ACTION_CHUNK_KEY)
    a[pad] = 1e6  # padded steps
    t = huge.get(keys.TACTILE_CHUNK_KEY)
    t[pad] = 1e6
    t.permute(0, 2, 1, 3)[~avail] = 1e6  # hands without sensors
    torch.manual_seed(1)
    out = loss(huge)
    torch.testing.assert_close(out["loss_action"], ref["loss_action"])
    torch.testing.assert_close(out["loss_tactile"], ref["loss_tactile"])
    (out["loss_action"] + out["loss_tactile"]).backward()
    assert all(torch.isfinite(p.grad).all() for p in policy.parameters() if p.grad is not None)


class _WrongWhereMasked(torch.nn.Module):
    """The true velocity, with huge errors on unused dims, padded steps and sensorless hands."""

    def forward(self, x1, x0, y1, y0, dim_mask, is_pad, avail):
        v, w = x1 - x0, tactile_to_flow(y1) - y0
        v = torch.where(dim_mask[:, None] & ~is_pad[..., None], v, 1e6)
        w = torch.where((avail[:, None] & ~is_pad[..., None])[..., None], w, -1e6)
        return v, w


def test_masked_velocity_errors_do_not_count():
    net = TensorDictModule(
        _WrongWhereMasked(),
        in_keys=[keys.ACTION_CHUNK_KEY, keys.ACTION_NOISE_KEY, keys.TACTILE_CHUNK_KEY,
                 keys.TACTILE_NOISE_KEY, keys.ACTION_MASK_KEY, keys.ACTION_IS_PAD_KEY,
                 keys.TACTILE_AVAILABLE_KEY],
        out_keys=[keys.ACTION_VELOCITY_KEY, keys.TACTILE_VELOCITY_KEY])
    out = FlowMatchingLoss(net)(_batch())
    assert out["loss_action"] == 0 and out["loss_tactile"] == 0


def test_without_tactile_prediction_there_is_no_tactile_loss():
    cfg = CFG.replace(tactile_expert=False)
    loss = FlowMatchingLoss(make_ttp_policy(cfg))
    assert not loss.predict_tactile
    out = loss(make_fake_batch(cfg, 2))
    assert "loss_tactile" not in out.keys() and out["loss_action"] > 0
    assert keys.TACTILE_CHUNK_KEY not in loss.in_keys


def test_set_keys_and_in_keys():
    loss = FlowMatchingLoss(_oracle())
    assert keys.ACTION_CHUNK_KEY in loss.in_keys and keys.ACTION_NOISY_KEY not in loss.in_keys
    loss.set_keys(action_is_pad="my_pad")
    assert "my_pad" in loss.in_keys
    td = _batch()
    td.rename_key_(keys.ACTION_IS_PAD_KEY, "my_pad")
    assert loss(td)["loss_action"] == 0
    loss.set_keys(action_is_pad=None)
    assert loss.tensor_keys.action_is_pad == keys.ACTION_IS_PAD_KEY
    with pytest.raises(KeyError, match="action_is_pad"):
        loss(td)


def test_wrong_injected_shapes_raise():
    loss = FlowMatchingLoss(_oracle())
    td = _batch()
    td.set(keys.ACTION_FLOW_TIME_KEY, torch.rand(3, 1))
    with pytest.raises(ValueError, match="flow_time"):
        loss(td)


@pytest.mark.parametrize("dist, mean", [("uniform", 0.5), ("beta", 0.999 * 0.4)])
def test_time_distributions(dist, mean):
    tau = sample_flow_time((20000,), distribution=dist, generator=torch.Generator().manual_seed(0))
    assert tau.min() >= 0 and tau.max() < 1
    assert abs(tau.mean().item() - mean) < 0.01
    with pytest.raises(ValueError, match="gauss"):
        sample_flow_time((2,), distribution="gauss")


def test_reduction_none_returns_the_unmasked_elements():
    loss = FlowMatchingLoss(_oracle(), reduction="none")
    out = loss(_batch())
    td = _batch()
    n = ((~td.get(keys.ACTION_IS_PAD_KEY))[..., None] & td.get(keys.ACTION_MASK_KEY)[:, None]).sum()
    assert out["loss_action"].shape == (n,)
    assert isinstance(out, TensorDict)


def test_the_input_batch_is_left_untouched():
    loss = FlowMatchingLoss(_oracle())
    td = make_fake_batch(CFG, 2)
    before = set(td.keys(True, True))
    loss(td)
    assert set(td.keys(True, True)) == before  # fresh noise and time on every call
