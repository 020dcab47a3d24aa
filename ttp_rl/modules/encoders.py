"""Observation and answer encoders: every input modality -> tokens of the model width.

All are pure tensor modules. Query-side (understanding width ``W``): images, language, state,
tactile history. Answer-side (expert width ``W_e``): noisy action chunk and noisy tactile chunk,
each with its own flow time.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "ImagePatchEncoder", "TextEncoder", "StateEncoder", "TactileHistoryEncoder",
    "QueryAssembler", "TimeEmbedding", "ActionChunkEncoder", "TactileChunkEncoder",
]


class ImagePatchEncoder(nn.Module):
    """uint8 images ``[B, V, 3, H, W]`` -> patch tokens ``[B, V * P, W]`` (``P = (H / p)**2``).

    Pixels are mapped to [-1, 1], cut into ``patch x patch`` patches by a strided convolution, and
    given learned patch-position and view embeddings.
    """

    def __init__(self, *, width: int, image_size: int, patch_size: int, num_views: int) -> None:
        super().__init__()
        self.image_size, self.num_views = image_size, num_views
        self.proj = nn.Conv2d(3, width, kernel_size=patch_size, stride=patch_size)
        n = (image_size // patch_size) ** 2
        self.pos = nn.Parameter(torch.randn(1, 1, n, width) * 0.02)
        self.view = nn.Parameter(torch.randn(1, num_views, 1, width) * 0.02)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, v = images.shape[:2]
        x = images.flatten(0, 1).to(self.proj.weight.dtype) * (2.0 / 255.0) - 1.0  # [B V, 3, H, W]
        x = self.proj(x).flatten(2).transpose(1, 2)  # [B V, P, W]
        x = x.view(b, v, x.shape[1], x.shape[2]) + self.pos + self.view  # [B, V, P, W]
        return x.flatten(1, 2)  # [B, V P, W]


class TextEncoder(nn.Module):
    """Token ids ``[B, T_l]`` -> ``[B, T_l, W]`` (embedding + learned positions)."""

    def __init__(self, *, width: int, vocab_size: int, max_len: int) -> None:
        super().__init__()
        self.embed = nn.Embedding(vocab_size, width)
        self.pos = nn.Parameter(torch.randn(1, max_len, width) * 0.02)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.embed(tokens) + self.pos[:, : tokens.shape[1]]


class StateEncoder(nn.Module):
    """Unified state ``[B, 200]`` and its mask ``[B, 200]`` -> one token ``[B, 1, W]``.

    Unused dims are zeroed (``where``, not multiplication, so NaN-free padding) and the mask is fed
    as a second 200-dim input, so "zero" and "absent" stay distinguishable.
    """

    def __init__(self, *, width: int, action_dim: int) -> None:
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(2 * action_dim, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, state: torch.Tensor, state_mask: torch.Tensor) -> torch.Tensor:
        x = torch.where(state_mask, state, torch.zeros_like(state))
        return self.proj(torch.cat([x, state_mask.to(x.dtype)], dim=-1)).unsqueeze(1)  # [B, 1, W]


class _TactileFrames(nn.Module):
    """Tactile frames ``[B, T, hands, taxels]`` + availability ``[B, hands]`` -> ``[B, T, W]``.

    One token per frame (both hands). Hands without a sensor are zeroed and flagged.
    """

    def __init__(self, *, width: int, num_hands: int, num_taxels: int) -> None:
        super().__init__()
        self.num_hands = num_hands
        self.proj = nn.Linear(num_hands * (num_taxels + 1), width)

    def forward(self, frames: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        b, t, h, n = frames.shape
        avail = available[:, None, :, None].expand(b, t, h, 1)  # [B, T, hands, 1]
        x = torch.where(avail, frames, torch.zeros_like(frames))
        x = torch.cat([x, avail.to(x.dtype)], dim=-1)  # [B, T, hands, taxels + 1]
        return self.proj(x.flatten(2))  # [B, T, W]


class TactileHistoryEncoder(nn.Module):
    """Strided history ``[B, L, hands, 351]`` in [0, 1] -> ``[B, L, W]`` (+ learned positions).

    Values are mapped to [-1, 1] first (the same affine map as the tactile flow space).
    """

    def __init__(self, *, width: int, history: int, num_hands: int, num_taxels: int) -> None:
        super().__init__()
        self.frames = _TactileFrames(width=width, num_hands=num_hands, num_taxels=num_taxels)
        self.pos = nn.Parameter(torch.randn(1, history, width) * 0.02)

    def forward(self, history: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        return self.frames(history * 2.0 - 1.0, available) + self.pos[:, : history.shape[1]]


class QueryAssembler(nn.Module):
    """The query ``S_Q``: the encoders' tokens concatenated, and its key mask (no weights).

    ``image_text=True`` (built-in understanding expert): ``(image [B, V P, W], text [B, T_l, W],
    text_mask [B, T_l], state [B, 1, W], tactile [B, L, W], history_is_pad [B, L])`` ->
    ``(tokens [B, N_q, W], mask [B, N_q])`` in the order image, language, state, tactile.
    ``image_text=False`` (InternVL, which embeds images and text itself): ``(state, tactile,
    history_is_pad)`` -> the state and tactile tokens ``[B, 1 + L, W]`` and their mask.
    """

    def __init__(self, *, image_text: bool = True) -> None:
        super().__init__()
        self.image_text = image_text

    def forward(self, *inputs: torch.Tensor):
        if self.image_text:
            image, text, text_mask, state, tactile, history_is_pad = inputs
        else:
            state, tactile, history_is_pad = inputs
        ones = torch.ones(state.shape[0], 1, dtype=torch.bool, device=state.device)
        extra = torch.cat([state, tactile], 1)  # [B, 1 + L, W]
        extra_mask = torch.cat([ones, ~history_is_pad], 1)  # [B, 1 + L]
        if not self.image_text:
            return extra, extra_mask
        img_mask = torch.ones(image.shape[:2], dtype=torch.bool, device=image.device)
        tokens = torch.cat([image, text, extra.to(image.dtype)], dim=1)  # [B, N_q, W]
        return tokens, torch.cat([img_mask, text_mask, extra_mask], dim=1)  # [B, N_q]


class TimeEmbedding(nn.Module):
    """Flow time ``tau [B]`` -> ``[B, W]`` (sinusoidal features and an MLP)."""

    def __init__(self, *, width: int, features: int = 256, max_period: float = 1000.0) -> None:
        super().__init__()
        half = features // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("freqs", freqs, persistent=False)
        self.mlp = nn.Sequential(nn.Linear(features, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        angles = (tau.to(self.freqs.dtype) * 1000.0)[:, None] * self.freqs[None]  # [B, F/2]
        feats = torch.cat([angles.sin(), angles.cos()], dim=-1).to(self.mlp[0].weight.dtype)
        return self.mlp(feats)


class ActionChunkEncoder(nn.Module):
    """Noisy action chunk ``[B, K, 200]`` and its flow-time embedding ``[B, W_e]`` (from
    :class:`TimeEmbedding`) -> ``[B, K, W_e]``."""

    def __init__(self, *, width: int, chunk: int, action_dim: int) -> None:
        super().__init__()
        self.proj = nn.Linear(action_dim, width)
        self.pos = nn.Parameter(torch.randn(1, chunk, width) * 0.02)

    def forward(self, x: torch.Tensor, time_emb: torch.Tensor) -> torch.Tensor:
        return self.proj(x) + time_emb[:, None] + self.pos[:, : x.shape[1]]

    def pooled(self, x: torch.Tensor, time_emb: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """``sum_k weights[:, k] * forward(x, time_emb)[:, k]`` -> ``[B, W_e]``, for step weights
        ``[B, K]`` that sum to 1 (or all 0: then zeros), computed on the pooled chunk: the encoder
        is affine per step, so pooling commutes with it (one projected token instead of ``K``)."""
        mass = weights.sum(1, keepdim=True)  # [B, 1]: 1, or 0 for an all-padded chunk
        x_bar = torch.einsum("bk,bkd->bd", weights, x)  # [B, 200]
        pos_bar = weights @ self.pos[0, : x.shape[1]].to(weights.dtype)  # [B, W_e]
        return (self.proj(x_bar) + time_emb) * mass + pos_bar


class TactileChunkEncoder(nn.Module):
    """Noisy tactile chunk ``[B, K, hands, 351]`` (flow space), flow-time embedding ``[B, W_e]``,
    availability ``[B, hands]`` -> ``[B, K, W_e]``."""

    def __init__(self, *, width: int, chunk: int, num_hands: int, num_taxels: int) -> None:
        super().__init__()
        self.frames = _TactileFrames(width=width, num_hands=num_hands, num_taxels=num_taxels)
        self.pos = nn.Parameter(torch.randn(1, chunk, width) * 0.02)

    def forward(self, x: torch.Tensor, time_emb: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        return self.frames(x, available) + time_emb[:, None] + self.pos[:, : x.shape[1]]

    def pooled(self, x: torch.Tensor, time_emb: torch.Tensor, available: torch.Tensor,
               weights: torch.Tensor) -> torch.Tensor:
        """Like :meth:`ActionChunkEncoder.pooled`: the ``weights [B, K]``-pooled embedding
        ``[B, W_e]`` of the chunk ``x [B, K, hands, 351]``, from one pooled frame (availability
        is constant over the chunk, so the frame encoder is affine in ``x``)."""
        mass = weights.sum(1, keepdim=True)  # [B, 1]: 1, or 0 for an all-padded chunk
        x_bar = torch.einsum("bk,bkhn->bhn", weights, x)[:, None]  # [B, 1, hands, 351]
        frame = self.frames(x_bar, available)[:, 0]  # [B, W_e]
        pos_bar = weights @ self.pos[0, : x.shape[1]].to(weights.dtype)  # [B, W_e]
        return (frame + time_emb) * mass + pos_bar
