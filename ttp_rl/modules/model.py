"""The TTP velocity model: understanding expert + state/tactile encoders + action/tactile experts.

Pure tensors in and out. Two schedules over the same weights:

- cached (openpi's): :meth:`TTPModel.encode_query` once, then :meth:`TTPModel.velocity` per
  denoising step, which runs only the answer tokens over the cached per-layer keys/values;
- packed (Being-H0.5's): :meth:`TTPModel.velocity_packed` runs ``[S_Q; S_A]`` as one sequence under
  a block mask every step. The query never attends to the answer, so both give the same velocity.

Shapes (``B`` flat batch): images uint8 ``[B, V, 3, H, W]``; tokens long / mask bool ``[B, T_l]``;
state / state_mask ``[B, 200]``; tactile_history ``[B, L, hands, 351]`` in [0, 1];
history_is_pad ``[B, L]``; tactile_available ``[B, hands]``; action chunks ``[B, K, 200]``; tactile
chunks ``[B, K, hands, 351]`` in flow space ([-1, 1]); flow times ``[B]``; chunk pad mask ``[B, K]``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from ttp_rl.modules.encoders import StateEncoder, TactileHistoryEncoder
from ttp_rl.modules.experts import TTPExperts
from ttp_rl.modules.transformer import attention_bias, packed_attention, packed_mask
from ttp_rl.modules.understanding import QueryContext

__all__ = ["Observation", "TTPModel"]


class Observation(NamedTuple):
    """The query's inputs (see the module docstring for shapes)."""

    images: torch.Tensor
    tokens: torch.Tensor
    tokens_mask: torch.Tensor
    state: torch.Tensor
    state_mask: torch.Tensor
    tactile_history: torch.Tensor
    history_is_pad: torch.Tensor
    tactile_available: torch.Tensor


class TTPModel(nn.Module):
    """The velocity field ``v_theta^m(x_tau^m, tau^m, H_{t,tau})`` for m in {act, tac}.

    Keyword Args:
        understanding: the understanding expert (``encode`` / optional ``embed`` + ``blocks``).
        experts: :class:`~ttp_rl.modules.experts.TTPExperts`.
        action_dim, history, num_hands, num_taxels: input sizes of the state and history
            encoders (which produce tokens in the understanding width).
        tactile_residual: the tactile flow space is the change from the last reading (see
            :mod:`ttp_rl.objectives.flow_matching`); the model's own computation is the same,
            its users (sampler, loss, velocity module) read this flag.
    """

    def __init__(self, *, understanding: nn.Module, experts: TTPExperts, action_dim: int,
                 history: int, num_hands: int, num_taxels: int,
                 tactile_residual: bool = False) -> None:
        super().__init__()
        self.tactile_residual = tactile_residual
        width = understanding.width
        self.understanding = understanding
        self.experts = experts
        self.state_encoder = StateEncoder(width=width, action_dim=action_dim)
        self.history_encoder = TactileHistoryEncoder(width=width, history=history,
                                                     num_hands=num_hands, num_taxels=num_taxels)

    @property
    def tactile_expert(self) -> bool:
        return self.experts.tactile_expert

    @property
    def mpg(self) -> bool:
        return self.experts.mpg is not None

    def _extra(self, obs: Observation):
        """State and tactile-history tokens ``[B, 1 + L, W]`` and their mask ``[B, 1 + L]``."""
        state = self.state_encoder(obs.state, obs.state_mask)  # [B, 1, W]
        hist = self.history_encoder(obs.tactile_history, obs.tactile_available)  # [B, L, W]
        ones = torch.ones(state.shape[0], 1, dtype=torch.bool, device=state.device)
        return torch.cat([state, hist], 1), torch.cat([ones, ~obs.history_is_pad], 1)

    def encode_query(self, obs: Observation, *, reserve: bool = False) -> QueryContext:
        """Run the understanding expert once: per-layer keys/values of ``S_Q``.

        ``reserve=True`` (inference, no autograd): return KV-cache buffers with room for the
        answer's ``E K`` keys/values, which :meth:`velocity` then fills in place every step.
        """
        extra, extra_mask = self._extra(obs)
        ctx = self.understanding.encode(obs.images, obs.tokens, obs.tokens_mask, extra, extra_mask)
        if not reserve:
            return ctx
        if torch.is_grad_enabled():
            raise RuntimeError("encode_query(reserve=True) fills buffers in place: use it under "
                               "torch.no_grad() / torch.inference_mode()")
        n = self.experts.num_experts * self.experts.chunk
        kv = []
        for k, v in ctx.kv:
            b, h, nq, d = k.shape
            kbuf, vbuf = k.new_empty(b, h, nq + n, d), v.new_empty(b, h, nq + n, d)
            kbuf[:, :, :nq].copy_(k)
            vbuf[:, :, :nq].copy_(v)
            kv.append((kbuf, vbuf))
        return QueryContext(tuple(kv), ctx.mask, n)

    def _anchors(self, anchor_act, anchor_tac, x_act, x_tac, available, is_pad, t_one):
        if not self.mpg:
            return None
        anchor_act = x_act if anchor_act is None else anchor_act
        anchor_tac = x_tac if anchor_tac is None else anchor_tac
        return self.experts.anchors(anchor_act, anchor_tac, available, is_pad, t_one)

    def velocity(self, ctx: QueryContext, x_act: torch.Tensor, tau_act: torch.Tensor,
                 x_tac: torch.Tensor | None, tau_tac: torch.Tensor | None,
                 tactile_available: torch.Tensor, *, is_pad: torch.Tensor | None = None,
                 anchor_act: torch.Tensor | None = None, anchor_tac: torch.Tensor | None = None,
                 directions: torch.Tensor | None = None):
        """Velocities from the cached query ``ctx``.

        Args:
            ctx: from :meth:`encode_query`. x_act ``[B, K, 200]``, tau_act ``[B]``, x_tac
                ``[B, K, hands, 351]`` (flow space), tau_tac ``[B]``, tactile_available
                ``[B, hands]``.

        Keyword Args:
            is_pad: bool ``[B, K]``; padded answer steps are not attended and not pooled.
            anchor_act / anchor_tac: the chunks MPG's anchors are encoded from (noise-free ``x1``
                in training); ``None`` = the inputs ``x_act`` / ``x_tac``.
            directions: MPG's ``[M, d]`` unit directions (``None`` = drawn afresh).

        Returns:
            ``(v_act [B, K, 200], v_tac [B, K, hands, 351] | None, gate [B] | None)``.
        """
        ex = self.experts
        times = ex.time_embeddings(tau_act, tau_tac, anchor=self.mpg)  # ([B, W_e], ...)
        xa = ex.embed(x_act, x_tac, tactile_available, times)  # [E, B, K, W_e]
        amask = ex.answer_mask(is_pad, xa.shape[1], xa.shape[2], xa.device)  # [B, E K]
        key_bias = attention_bias(torch.cat([ctx.mask, amask], dim=1), xa.dtype)  # [B, N_q + E K]
        write_at = None
        if ctx.reserved:
            if ctx.reserved != amask.shape[1]:
                raise ValueError(f"the KV cache reserves {ctx.reserved} answer slots, the answer "
                                 f"has {amask.shape[1]} tokens")
            write_at = ctx.mask.shape[1]
        for block, (k, v) in zip(ex.blocks, ctx.kv, strict=True):
            xa = block(xa, k, v, key_bias, write_at=write_at)
        anchors = self._anchors(anchor_act, anchor_tac, x_act, x_tac, tactile_available, is_pad,
                                times[2])
        return ex.decode(xa, amask, anchors, directions, x_act=x_act, times=times, x_tac=x_tac,
                         tau_tac=tau_tac)

    def velocity_packed(self, obs: Observation, x_act: torch.Tensor, tau_act: torch.Tensor,
                        x_tac: torch.Tensor | None, tau_tac: torch.Tensor | None, *,
                        is_pad: torch.Tensor | None = None, anchor_act: torch.Tensor | None = None,
                        anchor_tac: torch.Tensor | None = None,
                        directions: torch.Tensor | None = None):
        """Same as ``velocity(encode_query(obs), ...)`` computed as one packed sequence per layer.

        Backbones without ``supports_packed`` (e.g. InternVL) re-encode the query instead.
        """
        if not getattr(self.understanding, "supports_packed", False):
            return self.velocity(self.encode_query(obs), x_act, tau_act, x_tac, tau_tac,
                                 obs.tactile_available, is_pad=is_pad, anchor_act=anchor_act,
                                 anchor_tac=anchor_tac, directions=directions)
        ex = self.experts
        extra, extra_mask = self._extra(obs)
        xq, qmask = self.understanding.embed(obs.images, obs.tokens, obs.tokens_mask, extra, extra_mask)
        times = ex.time_embeddings(tau_act, tau_tac, anchor=self.mpg)  # ([B, W_e], ...)
        xa = ex.embed(x_act, x_tac, obs.tactile_available, times)  # [E, B, K, W_e]
        amask = ex.answer_mask(is_pad, xa.shape[1], xa.shape[2], xa.device)
        mask = attention_bias(packed_mask(qmask, amask), xq.dtype)  # [B, N, N]
        for qblock, eblock in zip(self.understanding.blocks, ex.blocks, strict=True):
            xq, xa = packed_attention(qblock, eblock, xq, xa, mask)
        anchors = self._anchors(anchor_act, anchor_tac, x_act, x_tac, obs.tactile_available,
                                is_pad, times[2])
        return ex.decode(xa, amask, anchors, directions, x_act=x_act, times=times, x_tac=x_tac,
                         tau_tac=tau_tac)

    def forward(self, obs: Observation, x_act: torch.Tensor, tau_act: torch.Tensor,
                x_tac: torch.Tensor | None, tau_tac: torch.Tensor | None, **kwargs):
        """Training forward: encode the query, then one velocity evaluation (see :meth:`velocity`)."""
        return self.velocity(self.encode_query(obs), x_act, tau_act, x_tac, tau_tac,
                             obs.tactile_available, **kwargs)
