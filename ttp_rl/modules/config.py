"""Frozen configs of the TTP model: ``tiny`` (CPU default), ``small`` and ``paper``.

A config only describes shapes and switches; :func:`ttp_rl.modules.policy.make_ttp_policy` reads it
once and builds every layer from explicit keyword arguments.

Token layout (the paper's VQA-style ``[S_Q; S_A]``, Section "Large Scale Tactile Pre-Training"):

- query ``S_Q``: ``V * (image_size / patch_size)**2`` image tokens, ``max_text_len`` language
  tokens, 1 state token, ``history`` tactile-history tokens (both hands in one token per frame);
- answer ``S_A``: ``chunk`` action tokens and, with the tactile expert, ``chunk`` tactile tokens
  (both hands in one token per step).

The tiny config keeps the paper's proportions: its 256 image tokens outnumber the 64 answer tokens
(the paper: 256 tokens per 448x448 image after pixel shuffle vs. 2 x 32 answer tokens).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

__all__ = ["TTPConfig", "get_config", "CONFIGS"]


@dataclass(frozen=True)
class TTPConfig:
    """Shapes and switches of the TTP policy.

    Attributes:
        width: hidden size of the built-in understanding expert (query stream).
        depth: transformer layers of the understanding expert; the experts have as many
            (Mixture-of-Transformers pairs layer ``i`` of each stream).
        heads: query heads of every attention layer.
        kv_heads: key/value heads (grouped-query attention when ``< heads``); ``None`` = ``heads``.
        head_dim: per-head size shared by all streams (MoT attends jointly); ``None`` =
            ``width // heads``.
        mlp_hidden: SwiGLU hidden size of the understanding expert; ``None`` = ``8/3 * width``
            rounded up to a multiple of 64.
        expert_width / expert_mlp_hidden: hidden and SwiGLU sizes of the action and tactile
            experts; ``None`` = the understanding expert's.
        image_size / patch_size / num_views: square input images, patch size of the built-in
            patch encoder, camera views ``V``.
        max_text_len: language tokens (byte-level tokenizer), ``T_l``.
        vocab_size: size of the byte-level vocabulary (see :mod:`ttp_rl.modules.tokenizer`).
        chunk: prediction horizon ``K`` (action and tactile chunk length).
        history: tactile history length ``L``.
        tactile_expert: build the tactile expert and predict future touch (``False`` is the paper's
            "w/o tac-pred" ablation).
        tactile_residual: the tactile flow runs on the change from the last observed reading,
            ``2 (O^+ - o_t)``, instead of the paper's ``2 O^+ - 1`` (ttp_rl's default, like
            openpi's relative actions; see :mod:`ttp_rl.objectives.flow_matching`). The policy's
            predicted touch is in data units either way.
        mpg: apply Tactile-Action Manifold-Preserving Gating (``False`` is "w/o MPG").
        mpg_lambda / mpg_tau / mpg_projections / mpg_dim: lambda, tau_g, the number ``M`` of random
            unit directions of the sliced Wasserstein distance, and the size of the shared
            projected space (``None`` = ``expert_width``).
        num_denoise_steps: Euler steps of the sampler (``N``; 10 as in openpi, Being-H0.5 uses 4).
        time_distribution: flow-time distribution of training, ``"beta"`` (Being-H0.5's
            Beta(1.5, 1)-shaped schedule) or ``"uniform"``.
        understanding: ``"builtin"`` (small transformer + patch encoder, trainable on a CPU) or
            ``"internvl"`` (a local InternVL-3.5 checkpoint through ``transformers``).
        vlm_path: the checkpoint directory when ``understanding == "internvl"``.
    """

    width: int = 384
    depth: int = 4
    heads: int = 6
    kv_heads: int | None = None
    head_dim: int | None = None
    mlp_hidden: int | None = None
    expert_width: int | None = None
    expert_mlp_hidden: int | None = None
    image_size: int = 64
    patch_size: int = 4
    num_views: int = 1
    max_text_len: int = 64
    vocab_size: int = 259
    chunk: int = 32
    history: int = 4
    tactile_expert: bool = True
    tactile_residual: bool = True
    mpg: bool = True
    mpg_lambda: float = 0.1
    mpg_tau: float = 1.0
    mpg_projections: int = 32
    mpg_dim: int | None = None
    num_denoise_steps: int = 10
    time_distribution: Literal["beta", "uniform"] = "beta"
    understanding: Literal["builtin", "internvl"] = "builtin"
    vlm_path: str | None = None

    def __post_init__(self) -> None:
        positive = ("width", "depth", "heads", "image_size", "patch_size", "num_views",
                    "max_text_len", "vocab_size", "chunk", "history", "mpg_projections",
                    "num_denoise_steps")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"TTPConfig.{name} must be a positive int, got {value!r}")
        if self.image_size % self.patch_size:
            raise ValueError(
                f"TTPConfig.image_size={self.image_size!r} is not a multiple of "
                f"patch_size={self.patch_size!r}"
            )
        if self.head_dim is None and self.width % self.heads:
            raise ValueError(
                f"TTPConfig.width={self.width!r} is not divisible by heads={self.heads!r}; "
                "set head_dim explicitly"
            )
        if self.heads % self.num_kv_heads:
            raise ValueError(
                f"TTPConfig.heads={self.heads!r} is not a multiple of kv_heads={self.kv_heads!r}"
            )
        if self.time_distribution not in ("beta", "uniform"):
            raise ValueError(
                f"TTPConfig.time_distribution must be 'beta' or 'uniform', got "
                f"{self.time_distribution!r}"
            )
        if self.understanding not in ("builtin", "internvl"):
            raise ValueError(
                f"TTPConfig.understanding must be 'builtin' or 'internvl', got {self.understanding!r}"
            )
        if self.understanding == "internvl" and not self.vlm_path:
            raise ValueError("TTPConfig.understanding='internvl' needs vlm_path (a local directory)")
        if self.mpg_lambda < 0 or self.mpg_tau <= 0:
            raise ValueError(
                f"TTPConfig needs mpg_lambda >= 0 and mpg_tau > 0, got {self.mpg_lambda!r}, "
                f"{self.mpg_tau!r}"
            )

    # -- derived sizes ----------------------------------------------------------------------
    @property
    def num_kv_heads(self) -> int:
        return self.heads if self.kv_heads is None else self.kv_heads

    @property
    def attn_head_dim(self) -> int:
        return self.width // self.heads if self.head_dim is None else self.head_dim

    @property
    def mlp_size(self) -> int:
        return self.mlp_hidden or _swiglu_size(self.width)

    @property
    def expert_size(self) -> int:
        return self.expert_width or self.width

    @property
    def expert_mlp_size(self) -> int:
        return self.expert_mlp_hidden or _swiglu_size(self.expert_size)

    @property
    def mpg_size(self) -> int:
        return self.mpg_dim or self.expert_size

    @property
    def num_image_tokens(self) -> int:
        return self.num_views * (self.image_size // self.patch_size) ** 2

    @property
    def num_query_tokens(self) -> int:
        return self.num_image_tokens + self.max_text_len + 1 + self.history

    @property
    def num_answer_tokens(self) -> int:
        return self.chunk * (2 if self.tactile_expert else 1)

    def replace(self, **changes) -> TTPConfig:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- presets ----------------------------------------------------------------------------
    @classmethod
    def tiny(cls, **changes) -> TTPConfig:
        """CPU default: width 384, 4 layers, 64x64 images in 4x4 patches (256 image tokens).

        The experts are half as wide as the understanding expert (192), the paper's proportion
        (Qwen3-0.6B-shaped experts, width 1024, beside InternVL-3.5-2B's 2048-wide LLM).
        """
        return cls(**{"expert_width": 192, **changes})

    @classmethod
    def small(cls, **changes) -> TTPConfig:
        """A mid-size model: width 768 (experts 384), 8 layers, 128x128 images in 8x8 patches."""
        base = dict(width=768, expert_width=384, depth=8, heads=12, image_size=128, patch_size=8,
                    max_text_len=64)
        return cls(**{**base, **changes})

    @classmethod
    def paper(cls, **changes) -> TTPConfig:
        """The paper's shapes: InternVL-3.5-2B understanding expert, Qwen3-0.6B-shaped experts.

        The understanding stream has InternVL-3.5-2B's language model shape (Qwen3-1.7B: width
        2048, 28 layers, 16 heads, 8 KV heads, head dim 128, SwiGLU 6144); the action and tactile
        experts are Qwen3-0.6B-shaped (width 1024, SwiGLU 3072, same heads). Images 448x448,
        chunk 32, history 4 (Table "Hyperparameters", pre-training). With
        ``understanding="builtin"`` (the default here, so the shapes can be instantiated on the
        meta device without a checkpoint) the vision tower is the built-in patch encoder with
        patch 28 (256 tokens, as InternVL's 14-px patches after the 0.5 pixel shuffle); pass
        ``understanding="internvl", vlm_path=...`` to use the real checkpoint.
        """
        base = dict(
            width=2048, depth=28, heads=16, kv_heads=8, head_dim=128, mlp_hidden=6144,
            expert_width=1024, expert_mlp_hidden=3072, image_size=448, patch_size=28,
            max_text_len=64, vocab_size=151_936,
        )
        return cls(**{**base, **changes})


def _swiglu_size(width: int) -> int:
    return -(-(8 * width // 3) // 64) * 64


CONFIGS = {"tiny": TTPConfig.tiny, "small": TTPConfig.small, "paper": TTPConfig.paper}


def get_config(name: str, **changes) -> TTPConfig:
    """The preset ``name`` (``"tiny"``, ``"small"``, ``"paper"``) with ``changes`` applied."""
    try:
        factory = CONFIGS[name]
    except KeyError:
        raise KeyError(f"unknown TTP config {name!r}; known: {sorted(CONFIGS)}") from None
    return factory(**changes)
