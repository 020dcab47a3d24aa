"""The one sampler: Euler integration, KV cache vs. recompute, output units."""

import pytest
import torch

from ttp_rl import keys
from ttp_rl.modules import euler_integrate, make_fake_batch, make_ttp_policy
from ttp_rl.objectives import tactile_from_flow, tactile_to_flow


def test_euler_is_exact_for_a_constant_velocity():
    x0 = [torch.randn(3, 4), torch.randn(3, 2, 5), None]
    v = [torch.randn(3, 4), torch.randn(3, 2, 5), None]
    for steps in (1, 4, 10):
        x1 = euler_integrate(lambda x, t, i: v, x0, steps)
        torch.testing.assert_close(x1[0], x0[0] + v[0])
        torch.testing.assert_close(x1[1], x0[1] + v[1])
        assert x1[2] is None
    times = []
    euler_integrate(lambda x, t, i: times.append((t, i)) or [torch.zeros(1)], [torch.zeros(1)], 4)
    assert times == [(0.0, 0), (0.25, 1), (0.5, 2), (0.75, 3)]
    with pytest.raises(ValueError, match="num_steps"):
        euler_integrate(lambda x, t, i: x, [torch.zeros(1)], 0)


def _obs(policy, td):
    return policy.observation_values(td)


def _velocity(policy, obs, x_act, tau_act, x_tac, tau_tac):
    """One velocity evaluation over the encoded query (the anchors: the inputs)."""
    return policy.experts.velocity(policy.encode(obs), x_act=x_act, tau_act=tau_act, x_tac=x_tac,
                                   tau_tac=tau_tac,
                                   tactile_available=obs[keys.TACTILE_AVAILABLE_KEY])


@pytest.mark.parametrize("changes", [{}, {"mpg": False}, {"tactile_expert": False},
                                     {"kv_heads": 1}])
def test_cached_and_uncached_sampling_agree(micro_factory, changes):
    cfg = micro_factory(**changes)
    torch.manual_seed(0)
    policy = make_ttp_policy(cfg, tokenize=False)
    td = make_fake_batch(cfg, 3, targets=False, generator=torch.Generator().manual_seed(1))
    obs = _obs(policy, td)
    results = []
    for use_cache in (True, False):
        torch.manual_seed(7)
        with torch.no_grad():
            results.append(policy.sampler.sample(obs, use_cache=use_cache))
    (a1, t1), (a2, t2) = results
    torch.testing.assert_close(a1, a2, rtol=1e-4, atol=1e-4)
    if cfg.tactile_expert:
        torch.testing.assert_close(t1, t2, rtol=1e-4, atol=1e-4)
    else:
        assert t1 is None and t2 is None


@pytest.mark.parametrize("residual", [True, False])
def test_sampler_integrates_the_model_velocity(micro_factory, residual):
    cfg = micro_factory(mpg=False, tactile_residual=residual)
    torch.manual_seed(0)
    policy = make_ttp_policy(cfg, tokenize=False)
    td = make_fake_batch(cfg, 2, targets=False)
    obs = _obs(policy, td)
    noise_act, noise_tac = torch.randn(2, cfg.chunk, 200), torch.randn(2, cfg.chunk, 2, 351)
    with torch.no_grad():
        a, t = policy.sampler.sample(obs, noise_act=noise_act, noise_tac=noise_tac, num_steps=1)
        tau = torch.zeros(2)
        v_act, v_tac, _ = _velocity(policy, obs, noise_act, tau, noise_tac, tau)
    torch.testing.assert_close(a, noise_act + v_act)
    y = noise_tac + v_tac  # flow space
    last = obs[keys.TACTILE_HISTORY_KEY][:, -1]  # o_t [B, hands, 351]
    torch.testing.assert_close(t, last[:, None] + y / 2 if residual else (y + 1) / 2)


def test_tactile_units_round_trip():
    x, ref = torch.rand(3, 5, 2, 351), torch.rand(3, 2, 351)
    torch.testing.assert_close(tactile_from_flow(tactile_to_flow(x)), x)
    torch.testing.assert_close(tactile_from_flow(tactile_to_flow(x, ref), ref), x)
    assert tactile_to_flow(torch.tensor([0.0, 1.0])).tolist() == [-1.0, 1.0]
    # residual: no change is the zero chunk
    assert tactile_to_flow(ref[:, None].expand_as(x), ref).abs().max() == 0


@pytest.mark.parametrize("residual", [True, False])
def test_policy_outputs_tactile_in_data_units(micro_factory, residual):
    cfg = micro_factory(tactile_residual=residual)
    policy = make_ttp_policy(cfg)
    td = make_fake_batch(cfg, 2, targets=False)
    out = policy(td.clone())
    tac = out.get(keys.TACTILE_SAMPLE_KEY)
    assert tac.shape == (2, cfg.chunk, 2, 351)
    # the tactile head reads out the clean chunk, zero-initialised: an untrained model's last
    # Euler step lands on "no change" from the last reading (residual) or on 0.5 (flow-space 0)
    centre = td.get(keys.TACTILE_HISTORY_KEY)[:, -1, None] if residual else torch.full_like(tac, 0.5)
    torch.testing.assert_close(tac, centre.expand_as(tac), rtol=0, atol=1e-5)


def test_tactile_head_clamps_at_one_over_n(micro_factory):
    """The tactile head divides by ``max(1 - tau, 1/N)``: an N-step sample lands exactly on the
    head's last clean-chunk read-out, and training times past ``1 - 1/N`` weigh no more."""
    cfg = micro_factory(num_denoise_steps=4)
    torch.manual_seed(0)
    policy = make_ttp_policy(cfg, tokenize=False)
    tactile = policy.experts.tactile
    assert tactile.min_remaining == 0.25
    torch.nn.init.normal_(tactile.head.weight, std=0.1)  # a non-trivial x1_hat
    seen = []
    hook = tactile.head.register_forward_hook(lambda m, i, o: seen.append(o))
    obs = _obs(policy, make_fake_batch(cfg, 2, targets=False))
    with torch.no_grad():
        _, tac = policy.sampler.sample(obs)
        assert len(seen) == 4
        x1_hat = seen[-1].view(2, cfg.chunk, 2, 351)
        last = obs[keys.TACTILE_HISTORY_KEY][:, -1]
        torch.testing.assert_close(tac, tactile_from_flow(x1_hat, last))
        seen.clear()
        x_act, x_tac = torch.randn(2, cfg.chunk, 200), torch.randn(2, cfg.chunk, 2, 351)
        _, v_tac, _ = _velocity(policy, obs, x_act, torch.full((2,), 0.5), x_tac,
                                torch.full((2,), 0.999))
        x1_hat = seen[-1].view(2, cfg.chunk, 2, 351)
        torch.testing.assert_close(v_tac, (x1_hat - x_tac) * 4)
    hook.remove()


def test_in_place_kv_buffers_match_concatenation(micro_factory):
    cfg = micro_factory()
    torch.manual_seed(0)
    policy = make_ttp_policy(cfg, tokenize=False)
    obs = _obs(policy, make_fake_batch(cfg, 2, targets=False))
    torch.manual_seed(3)
    a_grad, t_grad = policy.sampler.sample(obs)  # autograd on: concatenated keys/values
    torch.manual_seed(3)
    with torch.no_grad():
        a_buf, t_buf = policy.sampler.sample(obs)  # in-place KV-cache buffers
    torch.testing.assert_close(a_grad.detach(), a_buf)
    torch.testing.assert_close(t_grad.detach(), t_buf)
    with pytest.raises(RuntimeError, match="no_grad"):
        policy.experts.reserve(policy.encode(obs))
    with torch.no_grad():
        ctx = policy.experts.reserve(policy.encode(obs))
    assert ctx.reserved == 2 * cfg.chunk
    assert len(ctx.keys) == cfg.depth  # one buffer [B, H_kv, N_q + E K, D] per layer
    assert ctx.keys[0].shape[2] == ctx.mask.shape[1] + 2 * cfg.chunk


@pytest.mark.slow
def test_compiled_sampler_matches_eager(micro):
    """``compiled=True`` (torch.compile of the encoder and the step velocity) samples the same
    chunks as eager, in both schedules."""
    torch.manual_seed(0)
    eager = make_ttp_policy(micro, tokenize=False)
    compiled = make_ttp_policy(micro, tokenize=False, components=eager.components, compiled=True)
    td = make_fake_batch(micro, 2, targets=False, generator=torch.Generator().manual_seed(1))
    obs = _obs(eager, td)
    for use_cache in (True, False):
        out = []
        for policy in (eager, compiled):
            torch.manual_seed(7)
            with torch.inference_mode():
                out.append(policy.sampler.sample(obs, use_cache=use_cache))
        (a1, t1), (a2, t2) = out
        torch.testing.assert_close(a2, a1, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(t2, t1, rtol=1e-4, atol=1e-4)
