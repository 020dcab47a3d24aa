"""Tactile-Action Manifold-Preserving Gating (MPG): the paper's Eq. "mpg" (the gate and the
residual enhancement), applied where ttp_rl's layout puts it (see "Where it acts").

Given the flow-time-dependent context ``H`` (the answer tokens' features before velocity
decoding) and noise-free action / tactile anchors ``Z^act, Z^tac`` (mean-pooled token embeddings
of the clean chunks), MPG computes a per-sample reliability gate

    H^ = LN(E_obs(H)),  Z^m = LN(E_m(mean(Z^m))),
    D_m = 1/M sum_i W2^2(theta_i^T H^, theta_i^T Z^m),   D = mean_m D_m,   g = exp(-D / tau_g)

and the residual enhancement ``H~ = H + lambda [W (stopgrad(g) * E_obs(H)) + b]``.

Deliberate differences from Being-H0.5's code (their DiG-Flow port), following the paper:

- the gate is computed **per sample** (``g`` is ``[B]``), not one scalar per packed batch;
- the anchors are the **noise-free** chunks' embeddings (the experts' input encoders at flow time
  1), not embeddings encoded at the noise-end timestep;
- with the tactile expert switched off there is no tactile anchor and ``D = D_act``.

Where it acts (a deviation, not the paper's text). The paper's ``H_{t,tau}`` is "the suffix token
features projected to the VLM hidden space, including proprioceptive state, tactile observation,
noisy action, and noisy tactile prediction token features", gated before velocity decoding;
Being-H0.5's code gates the projected suffix before the transformer. ttp_rl puts the state and
tactile-observation tokens in the query ``S_Q`` (the paper's query/answer split, Section
"Architecture"), so its suffix is the answer tokens alone, and
:class:`~ttp_rl.modules.mot.MixtureOfTransformers` gates their final-layer features, after the
last joint layer and before the velocity heads: the state and tactile-observation tokens are not
gated. The anchors (:meth:`~ttp_rl.modules.mot.MixtureOfTransformers.velocity`'s
``anchor_act`` / ``anchor_tac``) are the clean target chunks in training
(:class:`~ttp_rl.objectives.FlowMatchingLoss`); at sampling time no clean chunk exists and the
sampler anchors on the previous Euler step's clean-chunk estimate (the noise itself at the first
step, :mod:`ttp_rl.modules.sampler`), a noisier anchor than training's.

The mean-pooled anchor is a single point, so each direction's sorted-projection distance is the
mean squared difference between the ``N`` token projections and the anchor's projection. It is
normalised by the number of (unpadded) tokens -- the squared 2-Wasserstein distance between the
uniform empirical measures -- so ``D`` does not grow with the token count. LayerNorms carry no
affine parameters (as in Being-H0.5), which keeps the shared space scale-invariant. Since ``g`` is
stop-gradient, ``E_act`` / ``E_tac`` receive no gradient: they stay the random projections they are
initialised as (true to Eq. "mpg", where they appear only inside ``g``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ManifoldPreservingGate", "random_directions", "sliced_wasserstein_to_anchor"]


def random_directions(num: int, dim: int, *, device=None, dtype=None,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """``num`` random unit directions ``[M, dim]`` (Gaussian, normalised)."""
    theta = torch.randn(num, dim, device=device, dtype=dtype, generator=generator)
    return theta / theta.norm(dim=-1, keepdim=True)


def sliced_wasserstein_to_anchor(x: torch.Tensor, anchor: torch.Tensor, directions: torch.Tensor,
                                 mask: torch.Tensor | None = None) -> torch.Tensor:
    """Sliced squared W2 between the token set ``x [B, N, d]`` and one anchor point ``[B, d]``.

    Args:
        x: ``[B, N, d]``; anchor: ``[B, d]``; directions: ``[M, d]`` unit vectors;
        mask: bool ``[B, N]``, True on tokens that count.

    Returns:
        ``[B]``: ``1/M sum_i mean_n (theta_i . x_n - theta_i . anchor)^2``.
    """
    px = x @ directions.T  # [B, N, M]
    pa = (anchor @ directions.T)[:, None, :]  # [B, 1, M]
    sq = (px - pa).pow(2).mean(-1)  # [B, N]
    if mask is None:
        return sq.mean(-1)
    w = mask.to(sq.dtype)
    return (sq * w).sum(-1) / w.sum(-1).clamp_min(1.0)


class ManifoldPreservingGate(nn.Module):
    """MPG on ``H [B, N, W]`` with ``num_anchors`` anchors ``[B, W]`` each.

    Keyword Args:
        width: ``W`` (expert width). dim: the shared projected space. num_projections: ``M``.
        lam: ``lambda``. tau: ``tau_g``. num_anchors: 2 (action, tactile) or 1 (action only).

    >>> gate = ManifoldPreservingGate(width=8, dim=4, num_projections=16, lam=0.1, tau=1.0)
    >>> h, g = gate(torch.randn(3, 5, 8), torch.randn(3, 2, 8))
    >>> h.shape, g.shape
    (torch.Size([3, 5, 8]), torch.Size([3]))
    """

    def __init__(self, *, width: int, dim: int, num_projections: int, lam: float, tau: float,
                 num_anchors: int = 2) -> None:
        super().__init__()
        self.dim, self.num_projections, self.lam, self.tau = dim, num_projections, lam, tau
        self.obs_proj = nn.Linear(width, dim)  # E_obs
        self.anchor_proj = nn.ModuleList(nn.Linear(width, dim) for _ in range(num_anchors))  # E_m
        self.out = nn.Linear(dim, width)  # W_MPG, b_MPG
        nn.init.zeros_(self.out.bias)

    def gate(self, e_obs: torch.Tensor, anchors: list[torch.Tensor],
             mask: torch.Tensor | None, directions: torch.Tensor) -> torch.Tensor:
        """``g [B]`` from ``E_obs(H) [B, N, d]`` and the anchors (no gradient)."""
        if len(anchors) != len(self.anchor_proj):
            raise ValueError(f"MPG expects {len(self.anchor_proj)} anchors, got {len(anchors)}")
        h_hat = F.layer_norm(e_obs, (self.dim,))
        dists = [
            sliced_wasserstein_to_anchor(h_hat, F.layer_norm(proj(z), (self.dim,)), directions, mask)
            for proj, z in zip(self.anchor_proj, anchors)
        ]
        d = torch.stack(dists, 0).mean(0)  # [B]
        return torch.exp(-d / self.tau)

    def forward(self, h: torch.Tensor, anchors: torch.Tensor | list[torch.Tensor],
                mask: torch.Tensor | None = None, directions: torch.Tensor | None = None):
        """Returns ``(H~ [B, N, W], g [B])`` from ``H [B, N, W]``, the anchors ``[B, E, W]`` (or a
        list of ``E`` tensors ``[B, W]``) and the token mask ``[B, N]``; ``directions [M, d]`` are
        drawn afresh if ``None``."""
        if isinstance(anchors, torch.Tensor):
            anchors = list(anchors.unbind(1))  # E x [B, W]
        if directions is None:
            directions = random_directions(self.num_projections, self.dim, device=h.device, dtype=h.dtype)
        e_obs = self.obs_proj(h)  # [B, N, d]
        with torch.no_grad():  # stopgrad(g): no gradient reaches H, the anchors or E_m through g
            g = self.gate(e_obs, anchors, mask, directions.to(e_obs.dtype))
        return h + self.lam * self.out(g[:, None, None] * e_obs), g
