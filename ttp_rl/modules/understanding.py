"""The understanding expert: a transformer over the query ``S_Q = [image, language, state, tactile]``.

One interface, two backbones:

- :class:`BuiltinUnderstanding` (default): a small pre-norm transformer over the query tokens
  that the policy's own encoders produce (patch, byte-level text, state and tactile-history
  tokens, :mod:`ttp_rl.modules.encoders`), trainable on a CPU;
- :class:`ttp_rl.modules.internvl.InternVLUnderstanding`: a local InternVL-3.5 checkpoint, which
  embeds the images and the instruction itself and takes the state and tactile tokens as extra
  query tokens.

Both return the per-layer keys/values of the query, stacked ``[B, depth, H_kv, N_q, D]`` (what the
experts attend to, and what the sampler caches), and its key mask ``[B, N_q]``. Backbones with
``supports_packed = True`` also expose ``blocks`` for the packed (Being-H0.5) schedule.
"""

from __future__ import annotations

import torch
import torch.utils.checkpoint
from torch import nn

from ttp_rl.modules.transformer import TransformerBlock, attention_bias

__all__ = ["BuiltinUnderstanding"]


class BuiltinUnderstanding(nn.Module):
    """Built-in understanding expert: a small pre-norm transformer over the query tokens.

    Keyword Args:
        width, depth, heads, kv_heads, head_dim, mlp_hidden: transformer shape.

    Forward: ``tokens [B, N_q, W]`` (the query, see
    :class:`~ttp_rl.modules.encoders.QueryAssembler`), ``mask`` bool ``[B, N_q]`` ->
    ``(keys, values [B, depth, H_kv, N_q, D], mask)``.
    """

    supports_packed = True
    #: recompute each layer in the backward instead of keeping its activations (activation
    #: checkpointing; :meth:`ttp_rl.modules.policy.TTPPolicy.set_activation_checkpointing`)
    checkpoint_layers = False

    def __init__(self, *, width: int, depth: int, heads: int, kv_heads: int, head_dim: int,
                 mlp_hidden: int) -> None:
        super().__init__()
        self.width, self.depth, self.kv_heads, self.head_dim = width, depth, kv_heads, head_dim
        self.blocks = nn.ModuleList(
            TransformerBlock(width, heads, kv_heads, head_dim, mlp_hidden) for _ in range(depth)
        )

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor):
        """Run the query stream once; returns every layer's keys/values, stacked.

        The last layer's attention and MLP are skipped: only its keys/values are ever used.
        """
        x = tokens
        bias = attention_bias(mask, x.dtype)  # [B, N_q], once for all layers
        ks, vs = [], []
        for i, block in enumerate(self.blocks):
            if i == len(self.blocks) - 1:
                _, k, v = block.qkv(x)
            elif self.checkpoint_layers and torch.is_grad_enabled():
                x, (k, v) = torch.utils.checkpoint.checkpoint(block, x, bias, use_reentrant=False)
            else:
                x, (k, v) = block(x, bias)
            ks.append(k)  # [B, H_kv, N_q, D]
            vs.append(v)
        return torch.stack(ks, 1), torch.stack(vs, 1), mask  # [B, depth, H_kv, N_q, D]
