"""Shared transformer layers: the query stream's block and the Mixture-of-Transformers expert block.

Both are pre-norm (RMSNorm) blocks with fused QKV projections, SwiGLU MLPs and
``scaled_dot_product_attention``. Each block splits its step into :meth:`qkv` and :meth:`finish`
so that the same weights serve three schedules:

- the query stream alone (:class:`TransformerBlock.forward`), returning its keys/values, which the
  sampler caches once per chunk;
- the answer stream over cached query keys/values (:class:`JointAttention`);
- one packed sequence ``[S_Q; S_A]`` under a block mask (:func:`packed_attention`), the way
  Being-H0.5 runs every denoising step.

Shapes: query tokens ``[B, N_q, W]``; answer tokens are expert-major ``[E, B, K, W_e]`` (``E``
experts with ``K`` tokens each: action, then tactile), so each expert projection is one ``bmm``
over all of its tokens. Keys/values are ``[B, H_kv, N, D]``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "EXPERT_WEIGHTS", "ExpertLayer", "JointAttention", "TransformerBlock", "attention",
    "attention_bias", "expert_linear", "init_expert_weight", "packed_attention", "packed_mask",
]


def attention_bias(key_mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """The additive form of a key mask: ``0`` where ``key_mask`` is True (may attend), ``-inf``
    where it is False; same shape (``[B, Nk]`` or ``[B, Nq, Nk]``), in ``dtype``.

    A forward that runs several layers over the same keys builds it once and passes it to every
    :func:`attention` call: the fused kernel takes an additive mask as is, while a bool mask is
    converted into this form again on every call.
    """
    if key_mask.dtype != torch.bool:
        raise TypeError(f"attention_bias: key_mask must be bool, got {key_mask.dtype}")
    return torch.zeros(key_mask.shape, dtype=dtype, device=key_mask.device).masked_fill(
        ~key_mask, float("-inf"))


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor | None):
    """Attention of ``q [B, H, Nq, D]`` over ``k, v [B, H_kv, Nk, D]``. ``key_mask``: bool
    ``[B, Nk]`` or ``[B, Nq, Nk]`` (True = may attend), or its additive float form from
    :func:`attention_bias` (preferred when several layers share it); every row must keep at least
    one key. Grouped-query attention when ``H_kv < H``.

    ``scaled_dot_product_attention`` everywhere, except for training on a CPU: there the fused
    kernel's backward runs several times slower than two batched matmuls (measured on this
    project's AMX machines in bf16), so the explicit ``softmax(q k^T / sqrt(D) + bias) v`` is used.
    """
    bias = None
    if key_mask is not None:
        if key_mask.dtype == torch.bool:
            key_mask = attention_bias(key_mask, q.dtype)
        # [B, 1, 1 | Nq, Nk]; the cast is a no-op unless autocast changed q's dtype
        bias = (key_mask[:, None, None, :] if key_mask.ndim == 2 else key_mask[:, None]).to(q.dtype)
    if q.is_cpu and torch.is_grad_enabled():
        b, h, nq, d = q.shape
        if k.shape[1] != h:
            k, v = k.repeat_interleave(h // k.shape[1], dim=1), v.repeat_interleave(h // k.shape[1], dim=1)
        nk = k.shape[2]
        qs = (q * d**-0.5).reshape(b * h, nq, d)  # scale the small operand, not the scores
        kt = k.transpose(-1, -2).reshape(b * h, d, nk)
        if bias is None:
            scores = torch.bmm(qs, kt)  # [B H, Nq, Nk]
        else:  # the additive bias fused into the matmul
            bias = bias.expand(b, h, bias.shape[2], nk).reshape(b * h, bias.shape[2], nk)
            scores = torch.baddbmm(bias, qs, kt)
        return (scores.softmax(dim=-1) @ v.reshape(b * h, nk, -1)).view(b, h, nq, -1)  # [B, H, Nq, D]
    return F.scaled_dot_product_attention(q, k, v, attn_mask=bias, enable_gqa=k.shape[1] != q.shape[1])


class SwiGLU(nn.Module):
    """``down(silu(gate(x)) * up(x))`` with gate and up fused; ``[*, W] -> [*, W]``."""

    def __init__(self, width: int, hidden: int) -> None:
        super().__init__()
        self.gate_up = nn.Linear(width, 2 * hidden, bias=False)
        self.down = nn.Linear(hidden, width, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate, up = self.gate_up(x).chunk(2, dim=-1)
        return self.down(F.silu(gate) * up)


class TransformerBlock(nn.Module):
    """A pre-norm transformer layer of the query stream (understanding expert).

    Args:
        width: ``W``. heads / kv_heads / head_dim: attention shape (``H``, ``H_kv``, ``D``).
        mlp_hidden: SwiGLU hidden size.
    """

    def __init__(self, width: int, heads: int, kv_heads: int, head_dim: int, mlp_hidden: int):
        super().__init__()
        self.heads, self.kv_heads, self.head_dim = heads, kv_heads, head_dim
        self.norm1 = nn.RMSNorm(width)
        self.qkv_proj = nn.Linear(width, (heads + 2 * kv_heads) * head_dim, bias=False)
        self.out_proj = nn.Linear(heads * head_dim, width, bias=False)
        self.norm2 = nn.RMSNorm(width)
        self.mlp = SwiGLU(width, mlp_hidden)

    def qkv(self, x: torch.Tensor):
        """``x [B, N, W]`` -> ``q [B, H, N, D]``, ``k, v [B, H_kv, N, D]``."""
        b, n, _ = x.shape
        qkv = self.qkv_proj(self.norm1(x))  # [B, N, (H + 2 H_kv) D]
        q, k, v = qkv.split(
            [self.heads * self.head_dim, self.kv_heads * self.head_dim, self.kv_heads * self.head_dim], -1
        )
        q = q.view(b, n, self.heads, self.head_dim).transpose(1, 2)  # [B, H, N, D]
        k = k.view(b, n, self.kv_heads, self.head_dim).transpose(1, 2)  # [B, H_kv, N, D]
        v = v.view(b, n, self.kv_heads, self.head_dim).transpose(1, 2)
        return q, k, v

    def finish(self, x: torch.Tensor, attn: torch.Tensor) -> torch.Tensor:
        """Residual update from the attention output ``attn [B, H, N, D]``; returns ``[B, N, W]``."""
        b, _, n, _ = attn.shape
        x = x + self.out_proj(attn.transpose(1, 2).reshape(b, n, -1))  # [B, N, H D]
        return x + self.mlp(self.norm2(x))

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None):
        """``x [B, N, W]``, ``key_mask`` bool ``[B, N]`` or its :func:`attention_bias` ->
        (``[B, N, W]``, (k, v))."""
        q, k, v = self.qkv(x)
        return self.finish(x, attention(q, k, v, key_mask)), (k, v)


#: An expert layer's weights, in ``x @ W`` layout: QKV, attention output, SwiGLU gate+up, down.
EXPERT_WEIGHTS = ("qkv", "out", "gate_up", "down")


def init_expert_weight(weight: torch.Tensor) -> None:
    """``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for an ``[in, out]`` (or stacked ``[E, in, out]``)
    weight, as ``nn.Linear`` draws its weight's scale."""
    bound = 1.0 / math.sqrt(weight.shape[-2])
    nn.init.uniform_(weight, -bound, bound)


class ExpertLayer(nn.Module):
    """One expert's weights in one Mixture-of-Transformers layer (no biases; ``x @ W`` layout).

    Its pre-norms are gain-free RMSNorms: a per-expert gain would be absorbed by the projection
    that follows, and dropping it saves two ops per layer and denoising step. The layer's
    computation is :class:`JointAttention`'s, over all experts' weights stacked.

    Args:
        width: ``W_e``. heads / kv_heads / head_dim: attention shape (``H_kv`` and ``D`` must
            equal the understanding expert's). mlp_hidden: SwiGLU size.

    Keyword Args:
        init: draw the weights (``False``: left uninitialised for a builder that draws several
            experts' weights in its own order, see :func:`ttp_rl.modules.policy.build_components`).
    """

    def __init__(self, width: int, heads: int, kv_heads: int, head_dim: int, mlp_hidden: int,
                 *, init: bool = True) -> None:
        super().__init__()
        self.qkv = nn.Parameter(torch.empty(width, (heads + 2 * kv_heads) * head_dim))
        self.out = nn.Parameter(torch.empty(heads * head_dim, width))
        self.gate_up = nn.Parameter(torch.empty(width, 2 * mlp_hidden))
        self.down = nn.Parameter(torch.empty(mlp_hidden, width))
        if init:
            for name in EXPERT_WEIGHTS:
                init_expert_weight(getattr(self, name))


def _rotate(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """RoPE in the half-rotation convention (Qwen's / Llama's): ``x cos + rot(x) sin``."""
    half = x.shape[-1] // 2
    return x * cos + torch.cat([-x[..., half:], x[..., :half]], -1) * sin


def expert_linear(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``E`` independent linear maps in one ``bmm``: ``x [E, B, K, in] @ weight [E, in, out]`` ->
    ``[E, B, K, out]``."""
    e, b, k, d = x.shape
    return torch.bmm(x.reshape(e, b * k, d), weight).view(e, b, k, -1)  # [E, B K, out] -> ...


class JointAttention:
    """The computation of one Mixture-of-Transformers layer of the answer stream.

    Each of the ``E`` experts (action, tactile) has its own QKV / output projections and SwiGLU
    (:class:`ExpertLayer`, stacked ``[E, ...]`` by the caller, see
    :meth:`ttp_rl.modules.mot.MixtureOfTransformers.stacked_weights`); all answer tokens attend
    jointly to the query's keys/values of the same layer and to the answer's own keys/values. The
    query never attends to the answer. Holds shapes only, no weights.

    Args:
        heads / kv_heads / head_dim: ``heads`` may differ from the query stream's; ``H_kv`` and
            ``D`` must equal it (the attention is shared).
    """

    def __init__(self, heads: int, kv_heads: int, head_dim: int) -> None:
        self.heads, self.kv_heads, self.head_dim = heads, kv_heads, head_dim

    def _project(self, x: torch.Tensor, w_qkv: torch.Tensor, rotary=None):
        """``x [E, B, K, W_e]`` -> per-expert ``q [E, B, K, H, D]``, ``k, v [E, B, K, H_kv, D]``
        (views of one projection). ``rotary = (cos, sin)``, each ``[E K, D]``: ``q`` and ``k``
        RMS-normalised over ``D`` and rotated (RoPE, the half-rotation convention) at the answer
        tokens' positions, expert-major (see :mod:`ttp_rl.modules.internvl`)."""
        e, b, n, _ = x.shape
        qkv = expert_linear(F.rms_norm(x, (x.shape[-1],), eps=1e-6), w_qkv)  # [E, B, K, (H + 2 H_kv) D]
        hd = self.head_dim
        q, k, v = qkv.split([self.heads * hd, self.kv_heads * hd, self.kv_heads * hd], -1)
        q, k = q.view(e, b, n, self.heads, hd), k.view(e, b, n, self.kv_heads, hd)
        if rotary is not None:
            cos, sin = (t.view(e, 1, n, 1, hd).to(q.dtype) for t in rotary)  # [E, 1, K, 1, D]
            q, k = (_rotate(F.rms_norm(t, (hd,), eps=1e-6), cos, sin) for t in (q, k))
        return q, k, v.view(e, b, n, self.kv_heads, hd)

    @staticmethod
    def _merge(t: torch.Tensor) -> torch.Tensor:
        """``[E, B, K, h, D]`` -> ``[B, h, E K, D]`` (experts' tokens in sequence order)."""
        e, b, n, h, d = t.shape
        return t.permute(1, 3, 0, 2, 4).reshape(b, h, e * n, d)

    def qkv(self, x: torch.Tensor, weights: tuple[torch.Tensor, ...], rotary=None):
        """``x [E, B, K, W_e]`` -> ``q [B, H, E K, D]``, ``k, v [B, H_kv, E K, D]``."""
        return tuple(self._merge(t) for t in self._project(x, weights[0], rotary))

    def finish(self, x: torch.Tensor, attn: torch.Tensor,
               weights: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """Residual update from ``attn [B, H, E K, D]``; returns ``[E, B, K, W_e]``."""
        _, w_out, w_gate_up, w_down = weights
        e, b, k, _ = x.shape
        attn = attn.view(b, self.heads, e, k, self.head_dim).permute(2, 0, 3, 1, 4)  # [E, B, K, H, D]
        x = x + expert_linear(attn.reshape(e, b, k, self.heads * self.head_dim), w_out)
        gate, up = expert_linear(F.rms_norm(x, (x.shape[-1],), eps=1e-6), w_gate_up).chunk(2, -1)
        return x + expert_linear(F.silu(gate) * up, w_down)

    def __call__(self, x: torch.Tensor, weights: tuple[torch.Tensor, ...], ctx_k: torch.Tensor,
                 ctx_v: torch.Tensor, key_mask: torch.Tensor, *,
                 write_at: int | None = None, rotary=None) -> torch.Tensor:
        """Answer tokens ``x [E, B, K, W_e]`` over cached ``ctx_k, ctx_v [B, H_kv, N_q, D]``.

        ``weights``: this layer's :data:`EXPERT_WEIGHTS`, stacked ``[E, in, out]``.
        ``key_mask`` bool ``[B, N_q + E K]``: the keys that may be attended (query keys, then
        answer keys; padding False), or its :func:`attention_bias`, built once per forward
        rather than per layer. ``write_at = N_q``: ``ctx_k, ctx_v`` are buffers
        ``[B, H_kv, N_q + E K, D]`` and the answer's keys/values are written into their tail in
        place (inference only) instead of being concatenated. ``rotary``: see :meth:`_project`.
        """
        if write_at is None:
            q, k, v = self.qkv(x, weights, rotary)
            k = torch.cat([ctx_k, k], dim=2)  # [B, H_kv, N_q + E K, D]
            v = torch.cat([ctx_v, v], dim=2)
        else:  # the answer's keys/values go straight into the buffers' tail: one copy each
            q, k, v = self._project(x, weights[0], rotary)  # [E, B, K, h, D]
            e, b, n = k.shape[:3]
            for new_kv, buf in ((k, ctx_k), (v, ctx_v)):  # [B, H_kv, E, K, D] views of the tail
                buf[:, :, write_at:].view(b, self.kv_heads, e, n, self.head_dim).copy_(
                    new_kv.permute(1, 3, 0, 2, 4))
            q, k, v = self._merge(q), ctx_k, ctx_v
        return self.finish(x, attention(q, k, v, key_mask), weights)


def packed_mask(query_mask: torch.Tensor, answer_mask: torch.Tensor) -> torch.Tensor:
    """Block mask ``[B, N, N]`` of the packed sequence (``N = N_q + E K``) from the key masks
    ``[B, N_q]`` and ``[B, E K]``: query rows see valid query keys only; answer rows see all
    valid keys."""
    nq = query_mask.shape[1]
    keys = torch.cat([query_mask, answer_mask], dim=1)  # [B, N]
    n = keys.shape[1]
    is_query = torch.arange(n, device=keys.device) < nq  # [N]
    block = ~(is_query[:, None] & ~is_query[None, :])  # [N, N]: query rows never see answer cols
    return keys[:, None, :] & block[None]  # [B, N, N]


def packed_attention(query_block: TransformerBlock, joint: JointAttention,
                     weights: tuple[torch.Tensor, ...], xq: torch.Tensor, xa: torch.Tensor,
                     mask: torch.Tensor):
    """One layer over the packed sequence ``[S_Q; S_A]`` with a block mask (Being-H0.5's schedule).

    Mathematically identical to :meth:`TransformerBlock.forward` followed by
    :meth:`JointAttention.__call__`; it recomputes the query and computes (then masks) the
    query-to-answer block.

    Args:
        query_block: the understanding expert's layer. joint, weights: the experts' layer and its
            stacked weights. xq: ``[B, N_q, W]``; xa: ``[E, B, K, W_e]``; mask: ``[B, N, N]`` from
            :func:`packed_mask` (bool, or its :func:`attention_bias`).

    Returns:
        The updated ``(xq, xa)``.
    """
    qq, kq, vq = query_block.qkv(xq)
    qa, ka, va = joint.qkv(xa, weights)
    nq = xq.shape[1]
    q = torch.cat([qq, qa], dim=2)  # [B, H, N_q + E K, D]
    k = torch.cat([kq, ka], dim=2)
    v = torch.cat([vq, va], dim=2)
    out = attention(q, k, v, mask)
    return query_block.finish(xq, out[:, :, :nq]), joint.finish(xa, out[:, :, nq:], weights)
