"""The action expert and the tactile expert: each owns its weights, end to end.

An expert is the answer-side half of one modality: its chunk encoder (noisy chunk + flow-time
embedding -> ``K`` answer tokens), one :class:`~ttp_rl.modules.transformer.ExpertLayer` per layer
of the understanding expert (Mixture-of-Transformers, as in Being-H0.5), its final RMSNorm gain
and its velocity head. The layers of the experts attend jointly, layer by layer, so they are run
together by :class:`~ttp_rl.modules.mot.MixtureOfTransformers`, which takes the expert modules; each
can be built, replaced or left out alone (leaving the tactile expert out is the paper's "w/o
tac-pred" ablation).

Shapes (flat batch ``B``): action ``[B, K, 200]``; tactile, in flow space (see
:mod:`ttp_rl.spaces.tactile_flow`), ``[B, K, hands, 351]``; flow times ``[B]``; flow-time
embeddings ``[B, W_e]``; answer tokens and features ``[B, K, W_e]``; availability ``[B, hands]``.

The velocity heads (the paper does not specify them; these are ttp_rl's choice). The ideal field
is ``v* = (E[x1 | x_tau] - x_tau) / (1 - tau)``, whose part ``-x_tau / (1 - tau)`` is the identity
on the noisy input: a narrow expert (tiny: 192 wide) cannot carry all ``hands x 351`` noisy taxels
(or the 200 action dims) of a step through one token to reproduce it, so both heads take ``x_tau``
directly:

- Action: ``v = W h + a(tau) x_tau``, a linear read-out plus a skip from ``x_tau`` scaled per
  sample by a learned scalar function of the flow time (``a = Linear(time_embedding(tau))``, zero
  at initialisation).
- Touch: ``v = (x1_hat - x_tau) / max(1 - tau, 1 / N)`` with ``x1_hat = W h`` the predicted clean
  chunk (zero-initialised: for residual touch, "no change"). Tactile readings are nearly binary
  and mostly persist; a learned skip leaves some of the noise on every taxel (measured: MAE 0.046
  on the taxels that do not change, which alone is more than the whole error of repeating the last
  reading), while this form removes it exactly: the sampler's last Euler step, from
  ``t = 1 - 1/N``, lands on ``x1_hat``. The clamp at ``1 / N`` (``min_remaining``; 0.1 for N = 10)
  changes nothing the sampler computes, but bounds the loss weight ``1 / max(1 - tau, 1/N)^2``
  that the velocity MSE puts on the ``x1_hat`` error: with a clamp of 0.05, more than half of the
  tactile loss's weight fell on the 3% of drawn times above ``1 - 1/N``, which the sampler never
  visits (measured on the main job, 600 steps: touch error 0.0667 with 0.05, 0.0637 with 0.1).
  Sampling with more than ``N`` steps leaves part of the noise of the steps past ``1 - 1/N``.
"""

from __future__ import annotations

import torch
from torch import nn

from ttp_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_FLOW_TIME_KEY,
    ACTION_NOISY_KEY,
    ACTION_VELOCITY_KEY,
    TACTILE_CHUNK_KEY,
    TACTILE_FLOW_TIME_KEY,
    TACTILE_NOISY_KEY,
    TACTILE_VELOCITY_KEY,
)
from ttp_rl.modules.encoders import ActionChunkEncoder, TactileChunkEncoder
from ttp_rl.modules.transformer import ExpertLayer

__all__ = ["ActionExpert", "TactileExpert"]


def _layers(*, width: int, depth: int, heads: int, kv_heads: int, head_dim: int,
            mlp_hidden: int, init: bool) -> nn.ModuleList:
    return nn.ModuleList(ExpertLayer(width, heads, kv_heads, head_dim, mlp_hidden, init=init)
                         for _ in range(depth))


class ActionExpert(nn.Module):
    """The action expert (``e = 0`` of the answer).

    Keyword Args:
        width: ``W_e``. depth: layers (= the understanding expert's). heads, kv_heads, head_dim:
            attention shape shared with the understanding expert. mlp_hidden: SwiGLU size.
        chunk: ``K``. action_dim: 200.
        init_layers: draw the layers' weights here (see :class:`ExpertLayer`).

    Attributes: ``encoder``, ``layers`` (one :class:`ExpertLayer` per layer), ``norm`` (the final
    RMSNorm's gain ``[W_e]``), ``head`` and ``skip`` (the velocity head); the keys of its
    modality, read and written by :class:`~ttp_rl.modules.mot.MixtureOfTransformers`.
    """

    noisy_key, flow_time_key = ACTION_NOISY_KEY, ACTION_FLOW_TIME_KEY
    velocity_key, chunk_key = ACTION_VELOCITY_KEY, ACTION_CHUNK_KEY

    def __init__(self, *, width: int, depth: int, heads: int, kv_heads: int, head_dim: int,
                 mlp_hidden: int, chunk: int, action_dim: int, init_layers: bool = True) -> None:
        super().__init__()  # construction order = the order the initialisation is drawn in
        self.encoder = ActionChunkEncoder(width=width, chunk=chunk, action_dim=action_dim)
        self.head = nn.Linear(width, action_dim)
        self.skip = _zero_linear(width, 1)  # a(tau), zero at initialisation
        self.layers = _layers(width=width, depth=depth, heads=heads, kv_heads=kv_heads,
                              head_dim=head_dim, mlp_hidden=mlp_hidden, init=init_layers)
        self.norm = nn.Parameter(torch.ones(width))

    def embed(self, x: torch.Tensor, time_emb: torch.Tensor,
              available: torch.Tensor | None = None) -> torch.Tensor:
        """Answer tokens ``[B, K, W_e]`` of the noisy chunk ``x [B, K, 200]``."""
        return self.encoder(x, time_emb)

    def pooled(self, x1: torch.Tensor, time_emb: torch.Tensor, weights: torch.Tensor,
               available: torch.Tensor | None = None) -> torch.Tensor:
        """MPG's anchor ``[B, W_e]``: the ``weights [B, K]``-pooled embedding of the clean chunk."""
        return self.encoder.pooled(x1, time_emb, weights)

    def decode(self, h: torch.Tensor, x: torch.Tensor, time_emb: torch.Tensor,
               tau: torch.Tensor) -> torch.Tensor:
        """Velocity ``[B, K, 200]`` from the features ``h [B, K, W_e]`` and the noisy chunk."""
        a = self.skip(time_emb).to(h.dtype)  # [B, 1]
        return self.head(h) + a[:, :, None] * x  # [B, K, 200]


class TactileExpert(nn.Module):
    """The tactile expert (``e = 1``): predicts the next ``K`` tactile readings of both hands.

    Keyword Args:
        width, depth, heads, kv_heads, head_dim, mlp_hidden, chunk: as :class:`ActionExpert`.
        num_hands, num_taxels: 2 and 351.
        min_remaining: the smallest ``1 - tau`` the head divides by; ``1 / N`` for a sampler of
            ``N`` Euler steps (see the module docstring).
        init_layers: as :class:`ActionExpert`.
    """

    noisy_key, flow_time_key = TACTILE_NOISY_KEY, TACTILE_FLOW_TIME_KEY
    velocity_key, chunk_key = TACTILE_VELOCITY_KEY, TACTILE_CHUNK_KEY

    def __init__(self, *, width: int, depth: int, heads: int, kv_heads: int, head_dim: int,
                 mlp_hidden: int, chunk: int, num_hands: int, num_taxels: int,
                 min_remaining: float = 0.1, init_layers: bool = True) -> None:
        super().__init__()
        if not 0.0 < min_remaining <= 1.0:
            raise ValueError(f"TactileExpert: min_remaining must be in (0, 1], got {min_remaining!r}")
        self.min_remaining = float(min_remaining)
        self.num_hands, self.num_taxels = num_hands, num_taxels
        self.encoder = TactileChunkEncoder(width=width, chunk=chunk, num_hands=num_hands,
                                           num_taxels=num_taxels)
        # reads out the clean chunk x1 (see decode); zero = "no change" for residual touch
        self.head = _zero_linear(width, num_hands * num_taxels)
        self.layers = _layers(width=width, depth=depth, heads=heads, kv_heads=kv_heads,
                              head_dim=head_dim, mlp_hidden=mlp_hidden, init=init_layers)
        self.norm = nn.Parameter(torch.ones(width))

    def embed(self, x: torch.Tensor, time_emb: torch.Tensor,
              available: torch.Tensor | None = None) -> torch.Tensor:
        """Answer tokens ``[B, K, W_e]`` of the noisy chunk ``x [B, K, hands, 351]``."""
        if available is None:
            raise ValueError("the tactile expert needs the tactile availability [B, hands]")
        return self.encoder(x, time_emb, available)

    def pooled(self, x1: torch.Tensor, time_emb: torch.Tensor, weights: torch.Tensor,
               available: torch.Tensor | None = None) -> torch.Tensor:
        """MPG's anchor ``[B, W_e]`` (see :meth:`ActionExpert.pooled`)."""
        return self.encoder.pooled(x1, time_emb, available, weights)

    def decode(self, h: torch.Tensor, x: torch.Tensor, time_emb: torch.Tensor,
               tau: torch.Tensor) -> torch.Tensor:
        """Velocity ``[B, K, hands, 351]`` (flow space) from ``h [B, K, W_e]`` and ``x``."""
        b, k = h.shape[:2]
        x1_hat = self.head(h).view(b, k, self.num_hands, self.num_taxels)
        remaining = (1.0 - tau).clamp_min(self.min_remaining).to(h.dtype)  # [B]
        return (x1_hat - x) / remaining[:, None, None, None]  # [B, K, hands, 351]


def _zero_linear(fan_in: int, fan_out: int) -> nn.Linear:
    layer = nn.Linear(fan_in, fan_out)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer
