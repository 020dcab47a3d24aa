"""The policy as a TensorDictSequential: keys, shapes, bad input, and overfitting a batch."""

import pytest
import torch
from tensordict import TensorDict

from ttp_rl import keys
from ttp_rl.modules import make_fake_batch, make_ttp_policy
from ttp_rl.objectives import FlowMatchingLoss

OBS_KEYS = {keys.IMAGE_KEY, keys.STATE_KEY, keys.STATE_MASK_KEY, keys.TACTILE_HISTORY_KEY,
            keys.TACTILE_HISTORY_IS_PAD_KEY, keys.TACTILE_AVAILABLE_KEY}


def test_keys_tell_the_truth(micro_factory):
    policy = make_ttp_policy(micro_factory())
    assert set(policy.in_keys) == OBS_KEYS | {keys.INSTRUCTION_KEY}
    assert keys.ACTION_SAMPLE_KEY in policy.out_keys and keys.TACTILE_SAMPLE_KEY in policy.out_keys
    policy = make_ttp_policy(micro_factory(tactile_expert=False), tokenize=False)
    assert set(policy.in_keys) == OBS_KEYS | {keys.INSTRUCTION_TOKENS_KEY,
                                              keys.INSTRUCTION_TOKENS_MASK_KEY}
    assert policy.out_keys == [keys.ACTION_SAMPLE_KEY]
    vel = policy.velocity_module
    assert keys.ACTION_NOISY_KEY in vel.in_keys and keys.TACTILE_NOISY_KEY not in vel.in_keys
    assert vel.out_keys == [keys.ACTION_VELOCITY_KEY]


def test_sample_shapes_any_batch_shape(micro_factory):
    cfg = micro_factory()
    policy = make_ttp_policy(cfg)
    td = make_fake_batch(cfg, 6, targets=False, generator=torch.Generator().manual_seed(0))
    out = policy(td.reshape(2, 3))
    assert out.get(keys.ACTION_SAMPLE_KEY).shape == (2, 3, cfg.chunk, 200)
    assert out.get(keys.TACTILE_SAMPLE_KEY).shape == (2, 3, cfg.chunk, 2, 351)
    # batch shape [2, 3] is the flat batch [6] reshaped
    torch.manual_seed(0)
    flat = policy(td.clone()).get(keys.ACTION_SAMPLE_KEY)
    torch.manual_seed(0)
    nested = policy(td.clone().reshape(2, 3)).get(keys.ACTION_SAMPLE_KEY)
    torch.testing.assert_close(nested.reshape(6, cfg.chunk, 200), flat)


def test_text_and_tokens_give_the_same_chunk(micro_factory):
    cfg = micro_factory()
    policy = make_ttp_policy(cfg)
    outs = []
    for instruction in ("text", "tokens"):
        td = make_fake_batch(cfg, 2, targets=False, instruction=instruction,
                             generator=torch.Generator().manual_seed(3))
        torch.manual_seed(0)
        outs.append(policy(td).get(keys.ACTION_SAMPLE_KEY))
    torch.testing.assert_close(outs[0], outs[1])


def test_native_action_through_the_embodiment_adapter(micro_factory):
    embodiments = pytest.importorskip("ttp_rl.spaces.embodiments")
    name = "human_mano" if _known(embodiments, "human_mano") else None
    if name is None:
        pytest.skip("no embodiment registered under the expected name")
    cfg = micro_factory()
    policy = make_ttp_policy(cfg, embodiment=name)
    out = policy(make_fake_batch(cfg, 2, targets=False))
    emb = embodiments.get_embodiment(name)
    torch.testing.assert_close(
        out.get(keys.ACTION_KEY),
        emb.from_unified(out.get(keys.ACTION_SAMPLE_KEY), strict=False))


def _known(module, name):
    try:
        module.get_embodiment(name)
        return True
    except KeyError:
        return False


@pytest.mark.parametrize("edit, match", [
    (lambda td: td.del_(keys.STATE_KEY), r"missing key \('observation', 'state'\): expected float \[\*B, 200\]"),
    (lambda td: td.set(keys.TACTILE_HISTORY_KEY, torch.rand(2, 3, 1, 351)),
     r"tactile_history.*\[\*B, 3, 2, 351\]"),
    (lambda td: td.set(keys.STATE_KEY, torch.full((2, 200), float("nan"))), "non-finite"),
    (lambda td: td.set(keys.IMAGE_KEY, torch.zeros(2, 1, 3, 8, 8, dtype=torch.uint8)),
     r"image.*\[\*B, 1, 3, 16, 16\]"),
    (lambda td: td.set(keys.IMAGE_KEY, torch.zeros(2, 1, 3, 16, 16)), "uint8"),
])
def test_bad_observations_name_the_key(micro_factory, edit, match):
    cfg = micro_factory()
    policy = make_ttp_policy(cfg)
    td = make_fake_batch(cfg, 2, targets=False)
    edit(td)
    with pytest.raises((KeyError, ValueError, TypeError, RuntimeError), match=match):
        policy(td)


def test_missing_training_key_names_the_key(micro_factory):
    cfg = micro_factory()
    policy = make_ttp_policy(cfg)
    td = make_fake_batch(cfg, 2)
    with pytest.raises(KeyError, match=r"missing key \('vla_action', 'noisy'\): expected float \[\*B, 4, 200\]"):
        policy.velocity_module(td)


def test_bad_training_batch_names_the_key(micro_factory):
    cfg = micro_factory()
    loss = FlowMatchingLoss(make_ttp_policy(cfg))
    td = make_fake_batch(cfg, 2)
    td.set(keys.ACTION_CHUNK_KEY, torch.randn(2, cfg.chunk + 1, 200))  # wrong chunk length
    with pytest.raises(ValueError, match="action_is_pad"):
        loss(td)
    td = make_fake_batch(cfg, 2)
    td.set(keys.TACTILE_CHUNK_KEY, torch.rand(2, cfg.chunk, 1, 351))  # mismatched hands
    with pytest.raises(ValueError, match=r"tactile.*\[\*B, 4, 2, 351\]"):
        loss(td)


def _fixed_noise_batch(cfg, b):
    """A fake training batch with its noise and flow times set (the loss uses them as given)."""
    g = torch.Generator().manual_seed(0)
    batch = make_fake_batch(cfg, b, generator=g)
    batch.set(keys.ACTION_NOISE_KEY, torch.randn(b, cfg.chunk, 200, generator=g))
    batch.set(keys.ACTION_FLOW_TIME_KEY, torch.rand(b, generator=g))
    batch.set(keys.TACTILE_NOISE_KEY, torch.randn(b, cfg.chunk, 2, 351, generator=g))
    batch.set(keys.TACTILE_FLOW_TIME_KEY, torch.rand(b, generator=g))
    return batch


def test_whole_policy_overfits_one_batch(micro_factory):
    torch.manual_seed(0)
    cfg = micro_factory(heads=4)
    policy = make_ttp_policy(cfg)
    loss_fn = FlowMatchingLoss(policy)
    # fixed noise and flow times turn flow matching into a regression the model can fit exactly
    batch = _fixed_noise_batch(cfg, 4)
    opt = torch.optim.Adam(loss_fn.parameters(), lr=1e-2)
    losses = []
    for _ in range(50):
        out = loss_fn(batch)
        total = out["loss_action"] + out["loss_tactile"]
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.detach())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
    # the loss trained the policy's own weights
    assert {id(p) for p in loss_fn.parameters()} == {id(p) for p in policy.parameters()}


def test_policy_runs_in_a_torchrl_rollout_and_collector(micro_factory):
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs import EnvBase

    cfg = micro_factory()
    proto = make_fake_batch(cfg, 1, targets=False)[0]

    class _Static(EnvBase):
        """An env whose observation is a fixed sample; the action is the chunk."""

        def __init__(self):
            super().__init__()
            obs = {k: Unbounded(shape=proto.get(k).shape, dtype=proto.get(k).dtype)
                   for k in proto.keys(True, True)}
            self.observation_spec = Composite(obs)
            self.action_spec = Composite({keys.ACTION_SAMPLE_KEY: Bounded(
                -10, 10, shape=(cfg.chunk, 200))})
            self.reward_spec = Unbounded(shape=(1,))

        def _reset(self, td):
            return proto.clone()

        def _step(self, td):
            out = proto.clone()
            out.set("reward", torch.zeros(1))
            out.set("done", torch.zeros(1, dtype=torch.bool))
            out.set("terminated", torch.zeros(1, dtype=torch.bool))
            return out

        def _set_seed(self, seed):
            return seed

    env = _Static()
    policy = make_ttp_policy(cfg, tokenize=False)
    rollout = env.rollout(3, policy)
    assert isinstance(rollout, TensorDict)
    assert rollout.get(keys.ACTION_SAMPLE_KEY).shape == (3, cfg.chunk, 200)
    from torchrl.collectors import Collector

    collector = Collector(env, policy, frames_per_batch=2, total_frames=2,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.get(keys.ACTION_SAMPLE_KEY).shape == (2, cfg.chunk, 200)


def test_key_map_renames_what_the_policy_reads_and_writes(micro_factory):
    cfg = micro_factory()
    pixels, out = ("observation", "pixels"), ("my_action", "chunk")
    policy = make_ttp_policy(cfg, key_map={keys.IMAGE_KEY: pixels, keys.ACTION_SAMPLE_KEY: out})
    assert pixels in policy.in_keys and keys.IMAGE_KEY not in policy.in_keys
    assert out in policy.out_keys and keys.ACTION_SAMPLE_KEY not in policy.out_keys
    assert pixels in policy.velocity_module.in_keys
    td = make_fake_batch(cfg, 2, targets=False)
    td.rename_key_(keys.IMAGE_KEY, pixels)
    assert policy(td).get(out).shape == (2, cfg.chunk, 200)


def test_state_dict_holds_each_weight_once(micro_factory):
    policy = make_ttp_policy(micro_factory())
    sd = policy.state_dict()
    assert all(name.startswith(("encoders.", "experts.")) for name in sd)
    ptrs = [t.data_ptr() for t in sd.values()]
    assert len(ptrs) == len(set(ptrs))
    # the velocity module trains the very parameters the sampler uses
    assert {id(p) for p in policy.velocity_module.parameters()} == {id(p) for p in policy.parameters()}


def test_activation_checkpointing_gives_the_same_gradients(micro_factory):
    cfg = micro_factory()
    policy = make_ttp_policy(cfg)
    td = _fixed_noise_batch(cfg, 3)
    loss = FlowMatchingLoss(policy)
    grads = []
    for enabled in (False, True):
        assert policy.set_activation_checkpointing(enabled) == ["understanding", "experts"]
        policy.zero_grad(set_to_none=True)
        torch.manual_seed(0)  # MPG's directions
        out = loss(td.clone())
        (out["loss_action"] + out["loss_tactile"]).backward()
        grads.append({n: p.grad.clone() for n, p in policy.named_parameters()
                      if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) > 10
    for name, grad in grads[0].items():
        torch.testing.assert_close(grads[1][name], grad, rtol=1e-5, atol=1e-6, msg=name)
