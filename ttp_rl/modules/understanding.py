"""The understanding expert: a transformer over the query ``S_Q = [image, language, state, tactile]``.

One interface, two backbones:

- :class:`BuiltinUnderstanding` (default): patch encoder + byte-level text embedding + a small
  pre-norm transformer, trainable on a CPU;
- :class:`ttp_rl.modules.internvl.InternVLUnderstanding`: a local InternVL-3.5 checkpoint.

Both implement ``encode(images, tokens, tokens_mask, extra, extra_mask) -> QueryContext``: the
per-layer keys/values of the query (what the experts attend to, and what the sampler caches) and
its key mask. ``extra [B, N_e, W]`` are the state and tactile-history tokens, which the policy's own
encoders produce in the backbone's width. Backbones with ``supports_packed = True`` also expose
``embed`` and ``blocks`` for the packed (Being-H0.5) schedule.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from ttp_rl.modules.encoders import ImagePatchEncoder, TextEncoder
from ttp_rl.modules.transformer import TransformerBlock, attention_bias

__all__ = ["QueryContext", "BuiltinUnderstanding"]


class QueryContext(NamedTuple):
    """The encoded query: ``kv[i] = (k, v)`` of layer ``i``, each ``[B, H_kv, N_q + reserved, D]``,
    and the key mask ``mask`` bool ``[B, N_q]`` (True on real tokens).

    ``reserved > 0`` (see :meth:`ttp_rl.modules.model.TTPModel.encode_query`): the key/value
    tensors are KV-cache buffers whose last ``reserved`` slots each denoising step overwrites with
    the answer's own keys/values, instead of concatenating (copying) the query's every step.
    """

    kv: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    mask: torch.Tensor
    reserved: int = 0


class BuiltinUnderstanding(nn.Module):
    """Built-in understanding expert.

    Keyword Args:
        width, depth, heads, kv_heads, head_dim, mlp_hidden: transformer shape.
        image_size, patch_size, num_views: image input (uint8 ``[B, V, 3, H, W]``).
        vocab_size, max_text_len: language input (``[B, T_l]``).
    """

    supports_packed = True

    def __init__(self, *, width: int, depth: int, heads: int, kv_heads: int, head_dim: int,
                 mlp_hidden: int, image_size: int, patch_size: int, num_views: int,
                 vocab_size: int, max_text_len: int) -> None:
        super().__init__()
        self.width, self.depth, self.kv_heads, self.head_dim = width, depth, kv_heads, head_dim
        self.image = ImagePatchEncoder(width=width, image_size=image_size, patch_size=patch_size,
                                       num_views=num_views)
        self.text = TextEncoder(width=width, vocab_size=vocab_size, max_len=max_text_len)
        self.blocks = nn.ModuleList(
            TransformerBlock(width, heads, kv_heads, head_dim, mlp_hidden) for _ in range(depth)
        )

    def embed(self, images: torch.Tensor, tokens: torch.Tensor, tokens_mask: torch.Tensor,
              extra: torch.Tensor, extra_mask: torch.Tensor):
        """Query tokens ``[B, N_q, W]`` in the order image, language, extra; mask ``[B, N_q]``."""
        img = self.image(images)  # [B, V P, W]
        txt = self.text(tokens)  # [B, T_l, W]
        x = torch.cat([img, txt, extra.to(img.dtype)], dim=1)  # [B, N_q, W]
        img_mask = torch.ones(img.shape[:2], dtype=torch.bool, device=img.device)
        return x, torch.cat([img_mask, tokens_mask, extra_mask], dim=1)

    def encode(self, images: torch.Tensor, tokens: torch.Tensor, tokens_mask: torch.Tensor,
               extra: torch.Tensor, extra_mask: torch.Tensor) -> QueryContext:
        """Run the query stream once; returns every layer's keys/values.

        The last layer's attention and MLP are skipped: only its keys/values are ever used.
        """
        x, mask = self.embed(images, tokens, tokens_mask, extra, extra_mask)
        bias = attention_bias(mask, x.dtype)  # [B, N_q], once for all layers
        kv = []
        for i, block in enumerate(self.blocks):
            if i == len(self.blocks) - 1:
                _, k, v = block.qkv(x)
                kv.append((k, v))
            else:
                x, (k, v) = block(x, bias)
                kv.append((k, v))
        return QueryContext(tuple(kv), mask)
