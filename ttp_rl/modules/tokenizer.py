"""The built-in byte-level tokenizer (no vocabulary file, nothing to download).

Ids: ``0`` padding, ``1`` begin-of-text, ``2`` end-of-text, ``3 + b`` for each UTF-8 byte ``b``
(vocabulary :data:`VOCAB_SIZE` = 259). Data pipelines call :func:`tokenize_instructions` to
pre-tokenize into ``("observation", "instruction_tokens")`` / ``..._mask``; the policy's
:class:`InstructionTokenizer` does the same for raw strings at ``"language_instruction"``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NonTensorData, NonTensorStack, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from ttp_rl.keys import INSTRUCTION_KEY, INSTRUCTION_TOKENS_KEY, INSTRUCTION_TOKENS_MASK_KEY

__all__ = [
    "PAD_ID", "BOS_ID", "EOS_ID", "VOCAB_SIZE",
    "tokenize_instructions", "detokenize", "instruction_strings", "InstructionTokenizer",
]

PAD_ID, BOS_ID, EOS_ID = 0, 1, 2
_OFFSET = 3
VOCAB_SIZE = 256 + _OFFSET


def tokenize_instructions(
    texts: Sequence[str], max_len: int, *, truncate: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tokenize instructions into ``[BOS, bytes..., EOS]`` right-padded to ``max_len``.

    Args:
        texts: ``B`` strings.
        max_len: ``T_l``, the number of token slots (BOS and EOS included).

    Keyword Args:
        truncate: cut instructions that do not fit (keeping BOS and EOS). ``False`` (default)
            raises ``ValueError`` naming the instruction instead of dropping text silently.

    Returns:
        ``tokens`` long ``[B, T_l]`` and ``mask`` bool ``[B, T_l]`` (True on real tokens).

    >>> tokens, mask = tokenize_instructions(["hi"], 6)
    >>> tokens.tolist(), mask.tolist()
    ([[1, 107, 108, 2, 0, 0]], [[True, True, True, True, False, False]])
    """
    if isinstance(texts, str):
        raise TypeError(f"tokenize_instructions expects a list of strings, got the string {texts!r}")
    if max_len < 2:
        raise ValueError(f"max_len must leave room for BOS and EOS, got {max_len!r}")
    tokens = torch.full((len(texts), max_len), PAD_ID, dtype=torch.long)
    for i, text in enumerate(texts):
        if not isinstance(text, str):
            raise TypeError(f"instruction {i}: expected str, got {type(text).__name__} {text!r}")
        ids = [b + _OFFSET for b in text.encode("utf-8")]
        if len(ids) + 2 > max_len:
            if not truncate:
                raise ValueError(
                    f"instruction {i} ({text!r}) needs {len(ids) + 2} tokens, more than "
                    f"max_len={max_len}; raise max_text_len or pass truncate=True"
                )
            ids = ids[: max_len - 2]
        row = [BOS_ID, *ids, EOS_ID]
        tokens[i, : len(row)] = torch.tensor(row, dtype=torch.long)
    return tokens, tokens != PAD_ID


def detokenize(tokens: torch.Tensor) -> list[str]:
    """Inverse of :func:`tokenize_instructions` for ``tokens [B, T_l]`` (special ids dropped)."""
    out = []
    for row in tokens.tolist():
        data = bytes(t - _OFFSET for t in row if t >= _OFFSET)
        out.append(data.decode("utf-8", errors="strict"))
    return out


def instruction_strings(value, batch_size: torch.Size, key: NestedKey) -> list[str]:
    """Flatten a NonTensorData/Stack (or list) of strings to ``prod(batch_size)`` strings."""
    if isinstance(value, NonTensorStack):
        value = value.tolist()
    elif isinstance(value, NonTensorData):
        value = value.data
    if isinstance(value, str):
        return [value] * max(1, batch_size.numel())
    flat: list = []

    def _walk(v):
        if isinstance(v, (list, tuple)):
            for u in v:
                _walk(u)
        else:
            flat.append(v)

    _walk(value)
    if len(flat) != max(1, batch_size.numel()):
        raise ValueError(
            f"key {key!r}: got {len(flat)} instructions for batch size "
            f"{list(batch_size)}"
        )
    return flat


class InstructionTokenizer(TensorDictModuleBase):
    """Write byte-level tokens for the raw instruction, unless tokens are already there.

    Reads ``INSTRUCTION_KEY`` (a string, or a NonTensorStack of strings, one per batch element);
    writes ``INSTRUCTION_TOKENS_KEY`` long ``[*B, T_l]`` and ``INSTRUCTION_TOKENS_MASK_KEY`` bool
    ``[*B, T_l]``. Pre-tokenized input takes precedence: if ``INSTRUCTION_TOKENS_KEY`` is present
    the tensordict passes through unchanged (a missing mask is then derived as ``tokens != 0``).

    Keyword Args:
        max_len: ``T_l``.
        truncate: see :func:`tokenize_instructions`.
        text_key, tokens_key, mask_key: the three keys (defaults: ttp_rl's layout).
    """

    def __init__(self, *, max_len: int, truncate: bool = False,
                 text_key: NestedKey = INSTRUCTION_KEY,
                 tokens_key: NestedKey = INSTRUCTION_TOKENS_KEY,
                 mask_key: NestedKey = INSTRUCTION_TOKENS_MASK_KEY) -> None:
        super().__init__()
        self.max_len = max_len
        self.truncate = truncate
        self.text_key, self.tokens_key, self.mask_key = text_key, tokens_key, mask_key
        self.in_keys = [text_key]
        self.out_keys = [tokens_key, mask_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tokens = tensordict.get(self.tokens_key, None)
        if tokens is not None:
            if tensordict.get(self.mask_key, None) is None:
                tensordict.set(self.mask_key, tokens != PAD_ID)
            return tensordict
        if tensordict.get(self.text_key, None) is None:
            raise KeyError(
                f"no instruction: expected raw strings at {self.text_key!r} or tokens long "
                f"[*B, T_l] at {self.tokens_key!r}"
            )
        bs = tensordict.batch_size
        texts = instruction_strings(tensordict.get(self.text_key), bs, self.text_key)
        tok, mask = tokenize_instructions(texts, self.max_len, truncate=self.truncate)
        device = tensordict.device
        tok, mask = tok.reshape(*bs, self.max_len), mask.reshape(*bs, self.max_len)  # [*B, T_l]
        if device is not None:
            tok, mask = tok.to(device), mask.to(device)
        tensordict.set(self.tokens_key, tok)
        tensordict.set(self.mask_key, mask)
        return tensordict
