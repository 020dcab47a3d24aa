"""Mixture-of-Transformers: the coupling that runs the action and tactile experts together.

In TTP (as in Being-H0.5) each layer of the understanding expert is paired with a layer of every
expert; the experts' answer tokens attend jointly to that layer's cached query keys/values and to
each other. That joint attention is the one place the experts meet, so it is one piece,
:class:`MixtureOfTransformers`, which takes the expert modules (each owning its weights, see
:mod:`ttp_rl.modules.experts`), the flow-time embedding they share and the gate (MPG). Per
velocity evaluation:

1. flow-time embeddings of ``tau_act``, ``tau_tac`` and (for MPG's anchors) ``t = 1``, one MLP call;
2. every expert embeds its noisy chunk: answer tokens ``[E, B, K, W_e]`` (action, then tactile);
3. ``depth`` joint layers (:class:`~ttp_rl.modules.transformer.JointAttention`) over the context;
4. each expert's final RMSNorm, then the gate on the features ``[B, E K, W_e]`` with the anchors
   (the clean chunks pooled and embedded at ``t = 1``), then each expert's velocity head.

The experts' layer weights are stacked ``[E, ...]`` for the joint layers, so each projection is one
``bmm`` over both experts' tokens (:meth:`MixtureOfTransformers.stacked_weights`; outside autograd
the stack is kept until a weight changes).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
import torch.utils.checkpoint
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

from ttp_rl.keys import (
    ACTION_IS_PAD_KEY,
    CONTEXT_KEYS_KEY,
    CONTEXT_MASK_KEY,
    CONTEXT_VALUES_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_HISTORY_KEY,
)
from ttp_rl.modules.encoders import TimeEmbedding
from ttp_rl.modules.transformer import (
    EXPERT_WEIGHTS,
    JointAttention,
    attention_bias,
    packed_attention,
    packed_mask,
)
from ttp_rl.spaces.tactile_flow import tactile_to_flow

__all__ = ["QueryContext", "MixtureOfTransformers"]


class QueryContext(NamedTuple):
    """The encoded query: per-layer ``keys`` / ``values`` ``[B, depth, H_kv, N_q, D]`` and the key
    mask ``mask`` bool ``[B, N_q]`` (True on real tokens).

    ``reserved > 0`` (:meth:`MixtureOfTransformers.reserve`): ``keys`` / ``values`` are tuples of
    per-layer KV-cache buffers ``[B, H_kv, N_q + reserved, D]`` whose last ``reserved`` slots each
    denoising step overwrites with the answer's own keys/values, instead of concatenating
    (copying) the query's every step.
    """

    keys: torch.Tensor | tuple[torch.Tensor, ...]
    values: torch.Tensor | tuple[torch.Tensor, ...]
    mask: torch.Tensor
    reserved: int = 0


class MixtureOfTransformers(TensorDictModuleBase):
    """The experts' stream: noisy chunks and flow times + the context -> velocities.

    Keyword Args:
        time: the flow-time embedding the experts share (:class:`TimeEmbedding`).
        action: the :class:`~ttp_rl.modules.experts.ActionExpert`.
        tactile: the :class:`~ttp_rl.modules.experts.TactileExpert`, or ``None`` ("w/o tac-pred").
        gate: MPG as a ``TensorDictModule`` whose module maps ``(features [B, E K, W_e],
            anchors [B, E, W_e], mask [B, E K], directions=[M, d] | None)`` to ``(features,
            gate [B])`` (:class:`~ttp_rl.modules.mpg.ManifoldPreservingGate`, or a user's own), or
            ``None`` ("w/o MPG").
        heads, kv_heads, head_dim: the joint attention's shape.
        tactile_residual: the tactile flow space is the change from the last reading; MPG's
            tactile anchor (from the clean chunk, in data units) is mapped into it.

    Its tensordict forward reads the context, the noisy chunks, flow times, pad mask and (with a
    gate) the clean chunks, and writes the velocities; the sampler calls :meth:`velocity` on
    tensors.
    """

    def __init__(self, *, time: TimeEmbedding, action: nn.Module, tactile: nn.Module | None,
                 gate: TensorDictModule | None, heads: int, kv_heads: int, head_dim: int,
                 tactile_residual: bool = False) -> None:
        super().__init__()
        if gate is not None and not isinstance(gate, TensorDictModule):
            raise TypeError(f"MixtureOfTransformers: the gate must be a TensorDictModule (a "
                            f"tensor module bound to keys), got {type(gate).__name__}")
        self.time, self.action, self.tactile, self.gate = time, action, tactile, gate
        self.joint = JointAttention(heads, kv_heads, head_dim)
        self.tactile_residual = tactile_residual
        #: recompute each joint layer in the backward (activation checkpointing; the cached path
        #: of :meth:`velocity`, which training runs)
        self.checkpoint_layers = False
        #: ``rotary(n, offset, dtype=, device=) -> (cos, sin) [n, D]``: the answer tokens' RoPE
        #: where the context keys were rotated (InternVL's language model; None: no RoPE, as the
        #: built-in understanding expert's keys have none)
        self.rotary = None
        self._rotary_cache: tuple | None = None
        depths = {len(e.layers) for e in self.experts}
        if len(depths) != 1:
            raise ValueError(f"MixtureOfTransformers: the experts have {sorted(depths)} layers; "
                             "every expert needs one layer per understanding layer")
        self.depth = depths.pop()
        self._stack_cache: tuple | None = None
        for p in self._layer_params():  # a backward: an optimizer step may follow
            p.register_post_accumulate_grad_hook(self._forget_stack)
        keys = [CONTEXT_KEYS_KEY, CONTEXT_VALUES_KEY, CONTEXT_MASK_KEY, ACTION_IS_PAD_KEY]
        for e in self.experts:
            keys += [e.noisy_key, e.flow_time_key]
        if tactile is not None:
            keys.append(TACTILE_AVAILABLE_KEY)
        if gate is not None:
            keys += [e.chunk_key for e in self.experts]
            if tactile is not None and tactile_residual:
                keys.append(TACTILE_HISTORY_KEY)
        self.in_keys = list(dict.fromkeys(keys))
        self.out_keys = [e.velocity_key for e in self.experts]

    @property
    def experts(self) -> list[nn.Module]:
        """The experts in answer order (action, then tactile)."""
        return [self.action] + ([self.tactile] if self.tactile is not None else [])

    @property
    def num_experts(self) -> int:
        return 1 + (self.tactile is not None)

    # -- weights ---------------------------------------------------------------------------
    def _stack(self) -> list[tuple[torch.Tensor, ...]]:
        experts = self.experts
        layers = []
        for i in range(self.depth):
            layers.append(tuple(torch.stack([getattr(e.layers[i], n) for e in experts])
                                for n in EXPERT_WEIGHTS))  # [E, in, out] each
        norm = torch.stack([e.norm for e in experts])[:, None, None]  # [E, 1, 1, W_e]
        return layers + [(norm,)]

    def stacked_weights(self) -> list[tuple[torch.Tensor, ...]]:
        """Per layer the :data:`EXPERT_WEIGHTS` of all experts stacked ``[E, in, out]``, then
        ``(norm [E, 1, 1, W_e],)``.

        Under autograd they are stacked afresh (the gradient reaches every expert's own
        weights). Outside it the stack is kept (the sampler asks once per chunk; restacking
        costs 1.7 ms of a 60 ms tiny bf16 chunk here) until a weight may have changed: a
        gradient was accumulated into one (the step of a fused optimizer, which does not bump
        the version counter, follows a backward), its version counter moved (any other in-place
        change, ``load_state_dict``), or it was replaced, moved or cast.
        """
        if torch.is_grad_enabled():
            return self._stack()
        params = self._layer_params()
        key = tuple((p._version, p.data_ptr(), p.dtype) for p in params)
        if self._stack_cache is None or self._stack_cache[0] != key:
            self._stack_cache = (key, self._stack())
        return self._stack_cache[1]

    def _layer_params(self) -> list[nn.Parameter]:
        params = [p for e in self.experts for layer in e.layers for p in layer.parameters()]
        return params + [e.norm for e in self.experts]

    def _forget_stack(self, _param=None) -> None:
        self._stack_cache = None

    # -- one velocity evaluation -----------------------------------------------------------
    def _begin(self, x_act, tau_act, x_tac, tau_tac, available, is_pad):
        """Time embeddings, answer tokens ``[E, B, K, W_e]`` and their key mask ``[B, E K]``."""
        b = tau_act.shape[0]
        taus = [tau_act]
        if self.tactile is not None:
            if x_tac is None or tau_tac is None:
                raise ValueError("the tactile expert needs the noisy tactile chunk and its flow "
                                 "time")
            taus.append(tau_tac)
        if self.gate is not None:
            taus.append(torch.ones_like(tau_act))  # MPG's noise-free anchors
        times = list(self.time(torch.cat(taus)).split(b))  # [B, W_e] each, from one MLP call
        xs = [x_act] + ([x_tac] if self.tactile is not None else [])
        tokens = [e.embed(x, t, available) for e, x, t in zip(self.experts, xs, times)]
        xa = torch.stack(tokens, 0)  # [E, B, K, W_e]
        e, _, k = xa.shape[:3]
        if is_pad is None:
            amask = torch.ones(b, e * k, dtype=torch.bool, device=xa.device)
        else:
            amask = (~is_pad).repeat(1, e)  # [B, E K]
        return times, xs, xa, amask

    def _anchors(self, anchors, xs, available, is_pad, t_one) -> torch.Tensor:
        """Noise-free anchors ``[B, E, W_e]``: the clean chunks embedded at flow time 1, mean-pooled
        over the unpadded steps (``anchors``: the clean chunks, ``None`` = the inputs ``xs``).

        The chunk encoders are affine per step, so the pooled embedding is computed as the
        embedding of the pooled chunk (one token instead of ``K``)."""
        x1 = [x if a is None else a for a, x in zip(anchors, xs)]
        b, k = x1[0].shape[:2]
        if is_pad is None:
            weights = x1[0].new_full((b, k), 1.0 / k)  # [B, K]
        else:
            w = (~is_pad).to(x1[0].dtype)  # [B, K]
            weights = w / w.sum(1, keepdim=True).clamp_min(1.0)  # all-padded rows: all zeros
        return torch.stack([e.pooled(x, t_one, weights, available)
                            for e, x in zip(self.experts, x1)], 1)  # [B, E, W_e]

    def _end(self, xa, amask, norm, times, xs, taus, anchors, available, is_pad, directions):
        """Final norms, the gate and the velocity heads: ``(v_act, v_tac | None, gate | None)``."""
        h = torch.nn.functional.rms_norm(xa, (xa.shape[-1],), eps=1e-6) * norm  # [E, B, K, W_e]
        g = None
        if self.gate is not None:
            z = self._anchors(anchors, xs, available, is_pad, times[-1])  # [B, E, W_e]
            e, b, k, w = h.shape
            flat = h.permute(1, 0, 2, 3).reshape(b, e * k, w)  # [B, E K, W_e]
            flat, g = self.gate.module(flat, z, amask, directions=directions)
            h = flat.view(b, e, k, w).permute(1, 0, 2, 3)  # [E, B, K, W_e]
        v = [ex.decode(h[i], xs[i], times[i], taus[i]) for i, ex in enumerate(self.experts)]
        return v[0], (v[1] if self.tactile is not None else None), g

    def velocity(self, ctx: QueryContext, *, x_act: torch.Tensor, tau_act: torch.Tensor,
                 x_tac: torch.Tensor | None = None, tau_tac: torch.Tensor | None = None,
                 tactile_available: torch.Tensor | None = None,
                 is_pad: torch.Tensor | None = None, anchor_act: torch.Tensor | None = None,
                 anchor_tac: torch.Tensor | None = None, directions: torch.Tensor | None = None,
                 weights: list | None = None):
        """Velocities over the cached context ``ctx``.

        Keyword Args:
            x_act ``[B, K, 200]``, tau_act ``[B]``; x_tac ``[B, K, hands, 351]`` (flow space),
                tau_tac ``[B]``, tactile_available ``[B, hands]`` (tactile expert only).
            is_pad: bool ``[B, K]``; padded answer steps are not attended and not pooled.
            anchor_act / anchor_tac: the chunks MPG's anchors are encoded from (noise-free ``x1``
                in training, in flow space); ``None`` = the inputs.
            directions: MPG's ``[M, d]`` unit directions (``None`` = drawn afresh by the gate).
            weights: :meth:`stacked_weights` (``None`` = fetched here).

        Returns:
            ``(v_act [B, K, 200], v_tac [B, K, hands, 351] | None, gate [B] | None)``.
        """
        weights = self.stacked_weights() if weights is None else weights
        times, xs, xa, amask = self._begin(x_act, tau_act, x_tac, tau_tac, tactile_available,
                                           is_pad)
        key_bias = attention_bias(torch.cat([ctx.mask, amask], dim=1), xa.dtype)  # [B, N_q + E K]
        write_at = None
        if ctx.reserved:
            if ctx.reserved != amask.shape[1]:
                raise ValueError(f"the KV cache reserves {ctx.reserved} answer slots, the answer "
                                 f"has {amask.shape[1]} tokens")
            write_at = ctx.mask.shape[1]
        # layer i's keys / values [B, H_kv, N, D]: the reserved per-layer buffers, or views of the
        # stacked context (unbind's backward is one stack, where each of 2 x depth slices would
        # scatter its gradient into a zero tensor of all layers)
        layer_keys, layer_values = ctx.keys, ctx.values
        if isinstance(layer_keys, torch.Tensor):
            layer_keys, layer_values = layer_keys.unbind(1), layer_values.unbind(1)
        rotary = None
        if self.rotary is not None:  # the answer continues the query's positions
            # the same for every Euler step of a chunk: computed once per shape, not per step
            key = (amask.shape[1], ctx.mask.shape[1], xa.dtype, xa.device)
            if self._rotary_cache is None or self._rotary_cache[0] != key:
                self._rotary_cache = (key, self.rotary(key[0], key[1], dtype=key[2],
                                                       device=key[3]))
            rotary = self._rotary_cache[1]
        recompute = self.checkpoint_layers and torch.is_grad_enabled() and write_at is None
        for i in range(self.depth):
            if recompute:
                xa = torch.utils.checkpoint.checkpoint(
                    self.joint, xa, weights[i], layer_keys[i], layer_values[i], key_bias,
                    rotary=rotary, use_reentrant=False)
            else:
                xa = self.joint(xa, weights[i], layer_keys[i], layer_values[i], key_bias,
                                write_at=write_at, rotary=rotary)
        return self._end(xa, amask, weights[-1][0], times, xs, [tau_act, tau_tac],
                         [anchor_act, anchor_tac], tactile_available, is_pad, directions)

    def velocity_packed(self, query_tokens: torch.Tensor, query_mask: torch.Tensor,
                        blocks: nn.ModuleList, *, x_act: torch.Tensor, tau_act: torch.Tensor,
                        x_tac: torch.Tensor | None = None, tau_tac: torch.Tensor | None = None,
                        tactile_available: torch.Tensor | None = None,
                        is_pad: torch.Tensor | None = None,
                        anchor_act: torch.Tensor | None = None,
                        anchor_tac: torch.Tensor | None = None,
                        directions: torch.Tensor | None = None, weights: list | None = None):
        """Same as :meth:`velocity`, computed as one packed sequence ``[S_Q; S_A]`` per layer
        (Being-H0.5's schedule): ``query_tokens [B, N_q, W]`` / ``query_mask [B, N_q]`` are the
        understanding expert's input, ``blocks`` its layers; keyword arguments as
        :meth:`velocity`."""
        weights = self.stacked_weights() if weights is None else weights
        times, xs, xa, amask = self._begin(x_act, tau_act, x_tac, tau_tac, tactile_available,
                                           is_pad)
        mask = attention_bias(packed_mask(query_mask, amask), query_tokens.dtype)  # [B, N, N]
        xq = query_tokens
        for i, qblock in enumerate(blocks):
            xq, xa = packed_attention(qblock, self.joint, weights[i], xq, xa, mask)
        return self._end(xa, amask, weights[-1][0], times, xs, [tau_act, tau_tac],
                         [anchor_act, anchor_tac], tactile_available, is_pad, directions)

    def reserve(self, ctx: QueryContext) -> QueryContext:
        """KV-cache buffers, one ``[B, H_kv, N_q + E K, D]`` per layer, holding ``ctx`` with room
        for the answer's ``E K`` keys/values, which :meth:`velocity` then fills in place every step
        (inference only: no autograd graph may be recorded). One buffer per layer, not one
        stacked tensor: a compiled step that writes into views of one input copies all of it back.
        """
        if torch.is_grad_enabled():
            raise RuntimeError("MixtureOfTransformers.reserve fills buffers in place: use it "
                               "under torch.no_grad() / torch.inference_mode()")
        n = self.num_experts * self.action.encoder.pos.shape[1]
        b, depth, h, nq, d = ctx.keys.shape
        bufs = []
        for src in (ctx.keys, ctx.values):
            layers = []
            for i in range(depth):
                buf = src.new_empty(b, h, nq + n, d)
                buf[:, :, :nq].copy_(src[:, i])
                layers.append(buf)
            bufs.append(tuple(layers))
        return QueryContext(bufs[0], bufs[1], ctx.mask, n)

    # -- the tensordict edge -----------------------------------------------------------------
    def velocity_values(self, values: Mapping) -> dict:
        """:meth:`velocity` on a mapping of this module's ``in_keys`` -> ``{velocity key: ...}``;
        the clean tactile chunk (data units) is mapped into the flow space for MPG's anchor."""
        ctx = QueryContext(values[CONTEXT_KEYS_KEY], values[CONTEXT_VALUES_KEY],
                           values[CONTEXT_MASK_KEY])
        experts = self.experts
        kw = {"x_act": values[experts[0].noisy_key], "tau_act": values[experts[0].flow_time_key],
              "is_pad": values[ACTION_IS_PAD_KEY]}
        if self.tactile is not None:
            kw.update(x_tac=values[self.tactile.noisy_key],
                      tau_tac=values[self.tactile.flow_time_key],
                      tactile_available=values[TACTILE_AVAILABLE_KEY])
        if self.gate is not None:
            kw["anchor_act"] = values[experts[0].chunk_key]
            if self.tactile is not None:
                # the clean chunk in the tactile flow space (residual: relative to o_t)
                ref = values[TACTILE_HISTORY_KEY][:, -1] if self.tactile_residual else None
                kw["anchor_tac"] = tactile_to_flow(values[self.tactile.chunk_key], ref)
        v = self.velocity(ctx, **kw)
        return dict(zip(self.out_keys, v[:len(self.out_keys)], strict=True))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = self.velocity_values({k: tensordict.get(k) for k in self.in_keys})
        tensordict.update(values)
        return tensordict

