"""The model as components: keyed TensorDictModules a user can list, compose, swap and drop."""

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn

from ttp_rl import keys
from ttp_rl.modules import ENCODER_NAMES, TTPConfig, make_fake_batch, make_ttp_policy
from ttp_rl.modules.legacy import is_legacy_state_dict, upgrade_state_dict
from ttp_rl.objectives import FlowMatchingLoss

ASSETS = Path(__file__).parent / "assets"


def test_every_component_is_a_keyed_tensordict_module(micro):
    policy = make_ttp_policy(micro)
    comps = policy.components
    assert list(comps) == [*ENCODER_NAMES, "experts", "gate"]
    for name, comp in comps.items():
        assert isinstance(comp, TensorDictModuleBase), name
        assert comp.in_keys and comp.out_keys, name
    table = policy.describe()
    for name in comps:
        assert name in table
    for part in ("experts.action", "experts.tactile"):  # the experts' own rows
        assert part in table
    assert "ttp.context.keys" in table and "vla_tactile.velocity" in table
    # every weight belongs to exactly one component
    owned = sum(sum(p.numel() for p in c.parameters()) for n, c in comps.items() if n != "gate")
    assert owned == sum(p.numel() for p in policy.parameters())


def test_encoders_and_understanding_alone_give_the_cached_context(micro):
    """A user's own head can sit on the context: the encoders and the understanding expert,
    composed as a TensorDictSequential on a tensordict, write what the sampler caches."""
    policy = make_ttp_policy(micro, tokenize=False)
    encoder = TensorDictSequential(*policy.encoders.values())
    assert set(encoder.out_keys) >= {keys.CONTEXT_KEYS_KEY, keys.CONTEXT_VALUES_KEY,
                                     keys.CONTEXT_MASK_KEY}
    td = make_fake_batch(micro, 3, targets=False)
    with torch.no_grad():
        out = encoder(td.clone())
        ctx = policy.encode(policy.observation_values(td))
    k = out.get(keys.CONTEXT_KEYS_KEY)
    n_q = micro.num_query_tokens
    assert k.shape == (3, micro.depth, micro.num_kv_heads, n_q, micro.attn_head_dim)
    torch.testing.assert_close(k, ctx.keys)
    torch.testing.assert_close(out.get(keys.CONTEXT_VALUES_KEY), ctx.values)
    assert torch.equal(out.get(keys.CONTEXT_MASK_KEY), ctx.mask)


class _MeanHistory(nn.Module):
    """A user's tactile-history encoder: each frame's hands averaged, then one linear map."""

    def __init__(self, width: int):
        super().__init__()
        self.proj = nn.Linear(351, width)

    def forward(self, history, available):  # [B, L, hands, 351], [B, hands] -> [B, L, W]
        w = available[:, None, :, None].to(history.dtype)
        return self.proj((history * w).sum(2) / w.sum(2).clamp_min(1.0))


class _NoGate(nn.Module):
    """The gate replaced by the identity (and a gate value of 1)."""

    def forward(self, features, anchors, mask, directions=None):
        return features, features.new_ones(features.shape[0])


def _train(policy, cfg, steps=3):
    loss = FlowMatchingLoss(policy)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    before = {n: p.detach().clone() for n, p in policy.named_parameters()}
    for i in range(steps):
        out = loss(make_fake_batch(cfg, 4, generator=torch.Generator().manual_seed(i)))
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        assert torch.isfinite(total)
        opt.zero_grad()
        total.backward()
        opt.step()
    return before


def test_a_users_component_replaces_ours_and_trains(micro):
    mine = TensorDictModule(_MeanHistory(micro.width),
                            in_keys=[keys.TACTILE_HISTORY_KEY, keys.TACTILE_AVAILABLE_KEY],
                            out_keys=[keys.QUERY_TACTILE_KEY])
    identity = TensorDictModule(_NoGate(), in_keys=[keys.ANSWER_FEATURES_KEY,
                                                    keys.ANSWER_ANCHORS_KEY, keys.ANSWER_MASK_KEY],
                                out_keys=[keys.ANSWER_FEATURES_KEY, keys.GATE_KEY])
    torch.manual_seed(0)
    policy = make_ttp_policy(micro, components={"tactile_history_encoder": mine, "gate": identity})
    assert policy.components["tactile_history_encoder"] is mine
    assert policy.components["gate"] is identity
    assert not any(".obs_proj." in n for n, _ in policy.named_parameters())  # no MPG weights
    before = _train(policy, micro)
    changed = {n for n, p in policy.named_parameters() if not torch.equal(p, before[n])}
    assert "encoders.tactile_history_encoder.module.proj.weight" in changed
    assert any(n.startswith("experts.tactile.") for n in changed)
    with torch.no_grad():  # and it samples, through the same components
        td = policy(make_fake_batch(micro, 2, targets=False))
    assert td.get(keys.TACTILE_SAMPLE_KEY).shape == (2, micro.chunk, 2, 351)


def test_the_tactile_expert_is_dropped_by_composition(micro):
    """"w/o tac-pred": leaving the tactile expert out removes its weights, its keys and its loss
    term; the rest of the model is the same."""
    torch.manual_seed(0)
    full = make_ttp_policy(micro)
    torch.manual_seed(0)
    blind = make_ttp_policy(micro, components={"tactile_expert": None})
    assert blind.experts.tactile is None and blind.experts.num_experts == 1
    assert keys.TACTILE_VELOCITY_KEY not in blind.velocity_module.out_keys
    assert keys.TACTILE_NOISY_KEY not in blind.velocity_module.in_keys
    names = {n for n, _ in blind.named_parameters()}
    assert not any(n.startswith("experts.tactile.") for n in names)
    out = FlowMatchingLoss(blind)(make_fake_batch(micro, 2))
    assert "loss_tactile" not in out.keys()
    # the understanding side is drawn before the experts, so the same seed gives it the same
    # weights (the state and history encoders are drawn after them, as they always were)
    sd = full.state_dict()
    same = [n for n in names if n.startswith(("encoders.image_encoder.", "encoders.text_encoder.",
                                              "encoders.understanding."))]
    assert same and all(torch.equal(blind.state_dict()[n], sd[n]) for n in same)


def test_components_of_another_policy_share_its_weights(micro):
    a = make_ttp_policy(micro)
    b = make_ttp_policy(micro, components=a.components, use_cache=False)
    assert {id(p) for p in a.parameters()} == {id(p) for p in b.parameters()}
    td = make_fake_batch(micro, 2, targets=False)
    out = []
    for policy in (a, b):
        torch.manual_seed(3)
        with torch.no_grad():
            out.append(policy(td.clone()).get(keys.ACTION_SAMPLE_KEY))
    torch.testing.assert_close(out[0], out[1], rtol=1e-4, atol=1e-4)  # cached vs packed


def test_unknown_or_required_components_are_refused(micro):
    with pytest.raises(ValueError, match="unknown components.*'tactile_encoder'"):
        make_ttp_policy(micro, components={"tactile_encoder": None})
    with pytest.raises(ValueError, match="'understanding' cannot be left out"):
        make_ttp_policy(micro, components={"understanding": None})


def test_a_checkpoint_from_before_the_components_computes_what_it_did():
    """A state dict written by the pre-component model (``...sampler.model.*``, the experts'
    layers stacked ``[2, ...]``), with inputs and the velocities that model computed, kept as a
    test asset (written once with ttp_rl at 6ca6a57): upgraded and loaded, today's policy
    computes the same velocities."""
    tensors = load_file(ASSETS / "legacy_micro.safetensors")
    legacy = {k[len("legacy/"):]: v for k, v in tensors.items() if k.startswith("legacy/")}
    assert is_legacy_state_dict(legacy)
    cfg = TTPConfig.tiny(width=32, expert_width=16, depth=1, heads=2, image_size=8, patch_size=8,
                         chunk=4, history=2, max_text_len=8, mpg_projections=8)
    policy = make_ttp_policy(cfg, tokenize=False)
    state = upgrade_state_dict(legacy)
    assert set(state) == set(policy.state_dict())
    policy.load_state_dict(state)
    td = TensorDict({tuple(k.split("/")[1:]): v for k, v in tensors.items()
                     if k.startswith("input/")}, batch_size=[2])
    torch.manual_seed(5)  # MPG's random directions, drawn as when the asset was written
    with torch.no_grad():
        out = policy.velocity_module(td.clone())
    for k, v in tensors.items():
        if k.startswith("output/"):
            # float tolerance: exact on the CPU that wrote the asset with its thread count;
            # other CPUs' and thread counts' kernels reduce in other orders
            torch.testing.assert_close(out.get(tuple(k.split("/")[1:])), v)
    # and the gradients of the stacked expert weights, now each expert's own (a training
    # forward: on a CPU with autograd on, attention takes its explicit path)
    torch.manual_seed(5)
    out = policy.velocity_module(td.clone())
    sum((out.get(k) ** 2).sum() for k in policy.velocity_module.out_keys).backward()
    grads = upgrade_state_dict({k[len("grad/"):]: v for k, v in tensors.items()
                                if k.startswith("grad/")})
    params = dict(policy.named_parameters())
    assert len(grads) == 4 * 2 + 2  # one layer's 4 weights and the norm, of 2 experts
    for name, g in grads.items():
        torch.testing.assert_close(params[name].grad, g)


def test_sampling_sees_every_weight_update(micro):
    """The experts' stacked weights, kept between chunks, follow every way a weight changes: a
    fused optimizer step (which does not bump version counters), an in-place edit, a loaded
    state dict and a cast."""
    torch.manual_seed(0)
    policy = make_ttp_policy(micro)
    experts = policy.experts

    def current():
        with torch.no_grad():
            kept = experts.stacked_weights()
        fresh = experts._stack()
        return all(torch.equal(a, b) for ka, kb in zip(kept, fresh) for a, b in zip(ka, kb))

    assert current()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2, fused=True)
    out = FlowMatchingLoss(policy)(make_fake_batch(micro, 2))
    (out["loss_action"] + out["loss_tactile"]).backward()
    opt.step()
    assert current()
    with torch.no_grad():
        experts.tactile.layers[0].qkv.mul_(2.0)
    assert current()
    other = make_ttp_policy(micro)
    policy.load_state_dict(other.state_dict())
    assert current()
    policy.to(torch.float64)
    assert current() and experts.stacked_weights()[0][0].dtype == torch.float64
