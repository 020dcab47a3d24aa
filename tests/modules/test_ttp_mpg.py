"""Tactile-Action Manifold-Preserving Gating."""

import pytest
import torch
import torch.nn.functional as F

from ttp_rl import keys
from ttp_rl.modules import ManifoldPreservingGate, make_fake_batch, make_ttp_policy
from ttp_rl.modules.mpg import random_directions, sliced_wasserstein_to_anchor


def test_sliced_wasserstein_matches_hand_computation():
    x, a = torch.randn(2, 5, 3), torch.randn(2, 3)
    theta = random_directions(4, 3)
    torch.testing.assert_close(theta.norm(dim=-1), torch.ones(4))
    mask = torch.tensor([[True] * 5, [True, True, False, False, False]])
    d = sliced_wasserstein_to_anchor(x, a, theta, mask)
    for b, n in ((0, 5), (1, 2)):
        want = sum(((x[b, :n] @ t - a[b] @ t) ** 2).mean() for t in theta) / 4
        torch.testing.assert_close(d[b], want)


def test_gate_values_and_formula():
    torch.manual_seed(0)
    gate = ManifoldPreservingGate(width=8, dim=6, num_projections=16, lam=0.1, tau=2.0)
    h = torch.randn(3, 5, 8)
    anchors = [torch.randn(3, 8), torch.randn(3, 8)]
    theta = random_directions(16, 6)
    out, g = gate(h, anchors, None, theta)
    assert g.shape == (3,) and ((g > 0) & (g <= 1)).all()
    e = gate.obs_proj(h)
    hh = F.layer_norm(e, (6,))
    d = torch.stack([sliced_wasserstein_to_anchor(hh, F.layer_norm(p(z), (6,)), theta)
                     for p, z in zip(gate.anchor_proj, anchors)]).mean(0)
    torch.testing.assert_close(g, torch.exp(-d / 2.0))
    torch.testing.assert_close(out, h + 0.1 * gate.out(g[:, None, None] * e))


def test_no_gradient_flows_through_the_gate():
    torch.manual_seed(0)
    gate = ManifoldPreservingGate(width=8, dim=6, num_projections=16, lam=0.5, tau=1.0)
    h = torch.randn(3, 5, 8, requires_grad=True)
    anchors = [torch.randn(3, 8, requires_grad=True) for _ in range(2)]
    theta = random_directions(16, 6)
    out, g = gate(h, anchors, None, theta)
    assert not g.requires_grad
    out.square().sum().backward()
    assert all(a.grad is None for a in anchors)
    assert all(p.grad is None for p in gate.anchor_proj.parameters())
    # d out / d h equals the derivative with g held constant
    h2 = h.detach().clone().requires_grad_(True)
    const = h2 + 0.5 * gate.out(g.detach()[:, None, None] * gate.obs_proj(h2))
    const.square().sum().backward()
    torch.testing.assert_close(h.grad, h2.grad)


@pytest.mark.parametrize("mpg", [True, False])
def test_training_reads_noise_free_anchors(mpg, micro_factory):
    cfg = micro_factory(mpg=mpg)
    torch.manual_seed(0)
    policy = make_ttp_policy(cfg)
    td = make_fake_batch(cfg, 2, generator=torch.Generator().manual_seed(1))
    td.set(keys.ACTION_NOISY_KEY, torch.randn(2, cfg.chunk, 200))
    td.set(keys.ACTION_FLOW_TIME_KEY, torch.rand(2))
    td.set(keys.TACTILE_NOISY_KEY, torch.randn(2, cfg.chunk, 2, 351))
    td.set(keys.TACTILE_FLOW_TIME_KEY, torch.rand(2))
    assert (keys.ACTION_CHUNK_KEY in policy.velocity_module.in_keys) == mpg
    assert (keys.TACTILE_CHUNK_KEY in policy.velocity_module.in_keys) == mpg
    torch.manual_seed(2)
    v1 = policy.velocity_module(td.clone()).get(keys.ACTION_VELOCITY_KEY)
    td2 = td.clone()
    td2.set(keys.ACTION_CHUNK_KEY, td.get(keys.ACTION_CHUNK_KEY) + 5.0)  # other clean anchors
    torch.manual_seed(2)
    v2 = policy.velocity_module(td2).get(keys.ACTION_VELOCITY_KEY)
    assert (not torch.allclose(v1, v2)) == mpg
