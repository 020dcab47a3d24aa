"""The action expert and the tactile expert (Mixture-of-Transformers answer stream).

As in Being-H0.5, each layer of the understanding expert is paired with an expert layer whose own
weights process the answer tokens, which attend to that layer's query keys/values and to the
answer itself (:class:`~ttp_rl.modules.transformer.ExpertBlock`). TTP's answer holds two experts
stacked on a leading axis: ``e = 0`` the action expert (``K`` noisy action tokens) and ``e = 1``
the tactile expert (``K`` noisy tactile tokens); with ``tactile_expert=False`` only the first
exists ("w/o tac-pred"). Each expert decodes a velocity for its own modality, after MPG.

Shapes: answer tokens ``[E, B, K, W_e]``; action ``[B, K, 200]``; tactile (flow space, see
:func:`ttp_rl.objectives.flow_matching.tactile_to_flow`) ``[B, K, hands, 351]``.
"""

from __future__ import annotations

import torch
from torch import nn

from ttp_rl.modules.encoders import ActionChunkEncoder, TactileChunkEncoder, TimeEmbedding
from ttp_rl.modules.mpg import ManifoldPreservingGate
from ttp_rl.modules.transformer import ExpertBlock, ExpertRMSNorm

__all__ = ["TTPExperts"]


class TTPExperts(nn.Module):
    """Encoders, MoT layers, MPG and velocity heads of the answer stream.

    Keyword Args:
        width: ``W_e``. depth: layers (= the understanding expert's). heads, kv_heads, head_dim:
            attention shape shared with the understanding expert. mlp_hidden: SwiGLU size.
        chunk: ``K``. action_dim, num_hands, num_taxels: output sizes.
        tactile_expert: build the tactile expert.
        mpg: build the gate; mpg_dim, mpg_projections, mpg_lambda, mpg_tau: its parameters.
        tactile_min_remaining: the smallest ``1 - tau`` the tactile head divides by; ``1 / N``
            for a sampler of ``N`` Euler steps (see :meth:`decode`).
    """

    def __init__(self, *, width: int, depth: int, heads: int, kv_heads: int, head_dim: int,
                 mlp_hidden: int, chunk: int, action_dim: int, num_hands: int, num_taxels: int,
                 tactile_expert: bool, mpg: bool, mpg_dim: int, mpg_projections: int,
                 mpg_lambda: float, mpg_tau: float, tactile_min_remaining: float = 0.1) -> None:
        super().__init__()
        if not 0.0 < tactile_min_remaining <= 1.0:
            raise ValueError("TTPExperts: tactile_min_remaining must be in (0, 1], got "
                             f"{tactile_min_remaining!r}")
        self.tactile_min_remaining = float(tactile_min_remaining)
        self.num_experts = 2 if tactile_expert else 1
        self.chunk = chunk
        self.tactile_expert = tactile_expert
        self.num_hands, self.num_taxels = num_hands, num_taxels
        self.time = TimeEmbedding(width=width)  # shared by both experts, one call per forward
        self.action_in = ActionChunkEncoder(width=width, chunk=chunk, action_dim=action_dim)
        self.action_out = nn.Linear(width, action_dim)
        # velocity-head skips from the noisy input, scaled by a learned function of the flow time
        # (zero-initialised): see :meth:`decode`
        self.action_skip = _zero_linear(width, 1)
        if tactile_expert:
            self.tactile_in = TactileChunkEncoder(width=width, chunk=chunk, num_hands=num_hands,
                                                  num_taxels=num_taxels)
            # reads out the clean chunk x1 (see decode); zero = "no change" for residual touch
            self.tactile_out = _zero_linear(width, num_hands * num_taxels)
        self.blocks = nn.ModuleList(
            ExpertBlock(self.num_experts, width, heads, kv_heads, head_dim, mlp_hidden)
            for _ in range(depth)
        )
        self.norm = ExpertRMSNorm(self.num_experts, width)
        self.mpg = (
            ManifoldPreservingGate(width=width, dim=mpg_dim, num_projections=mpg_projections,
                                   lam=mpg_lambda, tau=mpg_tau, num_anchors=self.num_experts)
            if mpg else None
        )

    def time_embeddings(self, tau_act: torch.Tensor, tau_tac: torch.Tensor | None, *,
                        anchor: bool) -> tuple[torch.Tensor, ...]:
        """Flow-time embeddings ``[B, W_e]`` of ``tau_act``, ``tau_tac`` (tactile expert only) and,
        with ``anchor=True``, of ``t = 1`` (MPG's noise-free anchors), from ONE MLP call.

        A forward needs each of them in two places (the answer encoders and the velocity heads'
        skips, see :meth:`decode`); computing them once keeps a denoising step to one time MLP.
        Returns ``(t_act, t_tac | None, t_one | None)``.
        """
        b = tau_act.shape[0]
        taus = [tau_act]
        if self.tactile_expert:
            if tau_tac is None:
                raise ValueError("the tactile expert needs the tactile flow time")
            taus.append(tau_tac)
        if anchor:
            taus.append(torch.ones_like(tau_act))
        emb = list(self.time(torch.cat(taus)).split(b))  # [B, W_e] each
        t_act = emb.pop(0)
        t_tac = emb.pop(0) if self.tactile_expert else None
        return t_act, t_tac, (emb.pop(0) if anchor else None)

    def embed(self, x_act: torch.Tensor, x_tac: torch.Tensor | None,
              tactile_available: torch.Tensor, times: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """Answer tokens ``[E, B, K, W_e]`` from the noisy chunks and their time embeddings
        (:meth:`time_embeddings`)."""
        t_act, t_tac = times[0], times[1]
        if not self.tactile_expert:
            return self.action_in(x_act, t_act)[None]  # [1, B, K, W_e]
        if x_tac is None:
            raise ValueError("the tactile expert needs the noisy tactile chunk")
        tokens = [self.action_in(x_act, t_act), self.tactile_in(x_tac, t_tac, tactile_available)]
        return torch.stack(tokens, 0)  # [E, B, K, W_e]

    def answer_mask(self, is_pad: torch.Tensor | None, batch: int, chunk: int,
                    device: torch.device) -> torch.Tensor:
        """Attendable answer keys ``[B, E K]`` from the chunk pad mask ``[B, K]``."""
        if is_pad is None:
            return torch.ones(batch, self.num_experts * chunk, dtype=torch.bool, device=device)
        return (~is_pad).repeat(1, self.num_experts)

    def anchors(self, x1_act: torch.Tensor, x1_tac: torch.Tensor | None,
                tactile_available: torch.Tensor, is_pad: torch.Tensor | None,
                t_one: torch.Tensor) -> list[torch.Tensor]:
        """Noise-free anchors: the clean chunks embedded at flow time 1 (``t_one [B, W_e]``),
        mean-pooled over the unpadded steps; a list of ``[B, W_e]`` (action, then tactile).

        The chunk encoders are affine per step, so the pooled embedding is computed as the
        embedding of the pooled chunk (one token instead of ``K``; see
        :meth:`~ttp_rl.modules.encoders.ActionChunkEncoder.pooled`).
        """
        b, k = x1_act.shape[:2]
        if is_pad is None:
            weights = x1_act.new_full((b, k), 1.0 / k)  # [B, K]
        else:
            w = (~is_pad).to(x1_act.dtype)  # [B, K]
            weights = w / w.sum(1, keepdim=True).clamp_min(1.0)  # all-padded rows: all zeros
        z = [self.action_in.pooled(x1_act, t_one, weights)]
        if self.tactile_expert:
            z.append(self.tactile_in.pooled(x1_tac, t_one, tactile_available, weights))
        return z

    def decode(self, xa: torch.Tensor, answer_mask: torch.Tensor,
               anchors: list[torch.Tensor] | None, directions: torch.Tensor | None, *,
               x_act: torch.Tensor, times: tuple[torch.Tensor, ...],
               x_tac: torch.Tensor | None = None, tau_tac: torch.Tensor | None = None):
        """Final norm, MPG and the velocity heads. The paper does not specify the heads; these
        are ttp_rl's choice. The ideal field is ``v* = (E[x1 | x_tau] - x_tau) / (1 - tau)``,
        whose part ``-x_tau / (1 - tau)`` is the identity on the noisy input: a narrow expert
        (tiny: 192 wide) cannot carry all ``hands x 351`` noisy taxels (or the 200 action dims)
        of a step through one token to reproduce it, so both heads take ``x_tau`` directly.

        - Action: ``v = W h + a(tau) x_tau``, a linear read-out plus a skip from ``x_tau`` scaled
          per sample by a learned scalar function of the flow time (``a = Linear(time_embedding
          (tau))``, zero at initialisation; ``times`` from :meth:`time_embeddings`).
        - Touch: ``v = (x1_hat - x_tau) / max(1 - tau, 1 / N)`` with ``x1_hat = W h`` the predicted
          clean chunk (zero-initialised: for residual touch, "no change"). Tactile readings are
          nearly binary and mostly persist; a learned skip leaves some of the noise on every
          taxel (measured: MAE 0.046 on the taxels that do not change, which alone is more than
          the whole error of repeating the last reading), while this form removes it exactly:
          the sampler's last Euler step, from ``t = 1 - 1/N``, lands on ``x1_hat``. The clamp at
          ``1 / N`` (``tactile_min_remaining``; 0.1 for N = 10) changes nothing the sampler
          computes, but bounds the loss weight ``1 / max(1 - tau, 1/N)^2`` that the velocity
          MSE puts on the ``x1_hat`` error: with a clamp of 0.05, more than half of the tactile
          loss's weight fell on the 3% of drawn times above ``1 - 1/N``, which the sampler
          never visits (measured on the main job, 600 steps: touch error 0.0667 with 0.05,
          0.0637 with 0.1). Sampling with more than ``N`` steps leaves part of the noise of the
          steps past ``1 - 1/N``.

        Returns ``(v_act [B, K, 200], v_tac [B, K, hands, 351] | None, gate [B] | None)``.
        """
        h = self.norm(xa)  # [E, B, K, W_e]
        gate = None
        if self.mpg is not None:
            if anchors is None:
                raise ValueError("MPG is on: the experts need the action/tactile anchors")
            e, b, k, w = h.shape
            flat = h.permute(1, 0, 2, 3).reshape(b, e * k, w)  # [B, E K, W_e]
            flat, gate = self.mpg(flat, anchors, answer_mask, directions)
            h = flat.view(b, e, k, w).permute(1, 0, 2, 3)  # [E, B, K, W_e]
        a_act = self.action_skip(times[0]).to(h.dtype)  # [B, 1]
        v_act = self.action_out(h[0]) + a_act[:, :, None] * x_act  # [B, K, 200]
        v_tac = None
        if self.tactile_expert:
            b, k = h.shape[1:3]
            if x_tac is None or tau_tac is None:
                raise ValueError("the tactile head needs the noisy tactile chunk and its flow time")
            x1_hat = self.tactile_out(h[1]).view(b, k, self.num_hands, self.num_taxels)
            remaining = (1.0 - tau_tac).clamp_min(self.tactile_min_remaining).to(h.dtype)  # [B]
            v_tac = (x1_hat - x_tac) / remaining[:, None, None, None]  # [B, K, hands, 351]
        return v_act, v_tac, gate


def _zero_linear(fan_in: int, fan_out: int) -> nn.Linear:
    layer = nn.Linear(fan_in, fan_out)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer
