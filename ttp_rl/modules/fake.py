"""Random inputs in the layout of ttp_rl's training samples, for tests, benchmarks and examples."""

from __future__ import annotations

import torch
from tensordict import NonTensorStack, TensorDict

from ttp_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_DIM,
    ACTION_IS_PAD_KEY,
    ACTION_MASK_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    INSTRUCTION_TOKENS_KEY,
    INSTRUCTION_TOKENS_MASK_KEY,
    NUM_HANDS,
    NUM_TAXELS,
    STATE_KEY,
    STATE_MASK_KEY,
    TACTILE_AVAILABLE_KEY,
    TACTILE_CHUNK_KEY,
    TACTILE_HISTORY_IS_PAD_KEY,
    TACTILE_HISTORY_KEY,
    TACTILE_KEY,
)
from ttp_rl.modules.config import TTPConfig
from ttp_rl.modules.tokenizer import tokenize_instructions

__all__ = ["make_fake_batch"]

_WORDS = ("pick", "the", "red", "cup", "wipe", "plate", "insert", "plug", "gently", "peel")


def make_fake_batch(config: TTPConfig, batch_size: int, *, targets: bool = True,
                    instruction: str = "tokens", generator: torch.Generator | None = None
                    ) -> TensorDict:
    """A random batch ``[B]`` with every key the policy (and, with ``targets``, the loss) reads.

    Keyword Args:
        targets: include the action/tactile chunks and their masks.
        instruction: ``"tokens"`` (pre-tokenized), ``"text"`` (raw strings only) or ``"both"``.
        generator: for reproducible draws.
    """
    c, b, g = config, batch_size, generator
    k, hands, n = c.chunk, NUM_HANDS, NUM_TAXELS
    texts = [" ".join(_WORDS[(i + j) % len(_WORDS)] for j in range(2 + i % 3)) for i in range(b)]
    state_mask = torch.zeros(b, ACTION_DIM, dtype=torch.bool)
    state_mask[:, 90:200] = True  # a MANO hand pair: beta + theta slots
    hist_pad = torch.zeros(b, c.history, dtype=torch.bool)
    hist_pad[0, : c.history - 1] = True  # the first sample sits at an episode start
    td = TensorDict({
        IMAGE_KEY: torch.randint(0, 256, (b, c.num_views, 3, c.image_size, c.image_size),
                                 dtype=torch.uint8, generator=g),
        STATE_KEY: torch.randn(b, ACTION_DIM, generator=g) * state_mask,
        STATE_MASK_KEY: state_mask,
        TACTILE_KEY: torch.rand(b, hands, n, generator=g),
        TACTILE_AVAILABLE_KEY: torch.ones(b, hands, dtype=torch.bool),
        TACTILE_HISTORY_KEY: torch.rand(b, c.history, hands, n, generator=g),
        TACTILE_HISTORY_IS_PAD_KEY: hist_pad,
    }, batch_size=[b])
    if instruction in ("tokens", "both"):
        tokens, mask = tokenize_instructions(texts, c.max_text_len, truncate=True)
        td.set(INSTRUCTION_TOKENS_KEY, tokens)
        td.set(INSTRUCTION_TOKENS_MASK_KEY, mask)
    if instruction in ("text", "both"):
        td.set(INSTRUCTION_KEY, NonTensorStack(*texts, batch_size=[b]))
    if instruction not in ("tokens", "text", "both"):
        raise ValueError(f"instruction must be 'tokens', 'text' or 'both', got {instruction!r}")
    if targets:
        is_pad = torch.zeros(b, k, dtype=torch.bool)
        is_pad[-1, k - max(1, k // 4):] = True  # the last sample runs past its episode end
        td.set(ACTION_CHUNK_KEY, torch.randn(b, k, ACTION_DIM, generator=g) * state_mask[:, None])
        td.set(ACTION_MASK_KEY, state_mask.clone())
        td.set(ACTION_IS_PAD_KEY, is_pad)
        td.set(TACTILE_CHUNK_KEY, torch.rand(b, k, hands, n, generator=g))
    if b > 1:
        td.get(TACTILE_AVAILABLE_KEY)[1, 0] = False  # a one-sensor embodiment
    return td
