"""The instruction tokenizer of a Hugging Face checkpoint (the InternVL understanding expert's).

A pretrained language model's embedding table means something only for its own tokenizer's ids:
the built-in byte-level ids (:mod:`ttp_rl.modules.tokenizer`) are valid indices into Qwen's table
but carry none of its meaning. :class:`CheckpointTokenizer` reads the tokenizer saved with the
checkpoint (``transformers.AutoTokenizer``, ``local_files_only``: nothing is downloaded) and
writes the same keys and shapes as :class:`~ttp_rl.modules.tokenizer.InstructionTokenizer`.

Prompt format: the checkpoint's own. Where its tokenizer has a chat template, an instruction is
one user turn of it (``apply_chat_template``, no generation prompt); otherwise the text with the
tokenizer's special tokens. Right padding with its ``pad_token_id`` (its EOS when it has none); an
instruction longer than ``max_len`` is refused with its text unless ``truncate=True``.

``transformers`` is imported lazily (``pip install 'ttp_rl[vlm]'``).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from ttp_rl.keys import INSTRUCTION_KEY, INSTRUCTION_TOKENS_KEY, INSTRUCTION_TOKENS_MASK_KEY
from ttp_rl.modules.tokenizer import instruction_strings

__all__ = ["CheckpointTokenizer", "load_checkpoint_tokenizer"]

_FILES = ("tokenizer.json", "tokenizer_config.json", "vocab.json", "tokenizer.model")


def load_checkpoint_tokenizer(path: str | os.PathLike):
    """The ``transformers`` tokenizer saved in the checkpoint folder ``path`` (local only).

    Raises ``FileNotFoundError`` naming the folder and the files looked for when it has none."""
    folder = Path(path)
    if not any((folder / f).exists() for f in _FILES):
        raise FileNotFoundError(
            f"{folder}: no tokenizer (none of {', '.join(_FILES)}); the understanding expert's "
            f"language model needs its own tokenizer's ids: save the checkpoint's tokenizer "
            f"there, or build the policy with tokenize=False and pre-tokenize the instructions "
            f"into {INSTRUCTION_TOKENS_KEY!r}")
    try:
        from transformers import AutoTokenizer
    except ImportError as err:
        raise ImportError("the checkpoint's tokenizer needs `transformers`: pip install "
                          "'ttp_rl[vlm]'") from err
    return AutoTokenizer.from_pretrained(str(folder), local_files_only=True)


class CheckpointTokenizer(TensorDictModuleBase):
    """Write the checkpoint tokenizer's ids for the raw instruction, unless tokens are there.

    Reads ``INSTRUCTION_KEY`` (strings, one per batch element); writes ``INSTRUCTION_TOKENS_KEY``
    long ``[*B, T_l]`` and ``INSTRUCTION_TOKENS_MASK_KEY`` bool ``[*B, T_l]``. Pre-tokenized
    input passes through (a missing mask is derived as ``tokens != pad id``).

    Keyword Args:
        path: the checkpoint folder holding the tokenizer (or pass ``tokenizer``).
        tokenizer: a ``transformers`` tokenizer already loaded.
        max_len: ``T_l``.
        truncate: cut instructions that do not fit instead of raising ``ValueError``.
        chat_template: wrap an instruction as a user turn of the tokenizer's chat template;
            ``None``: whenever the tokenizer has one.
        text_key, tokens_key, mask_key: the three keys (defaults: ttp_rl's layout).
    """

    def __init__(self, *, path: str | os.PathLike | None = None, tokenizer=None, max_len: int,
                 truncate: bool = False, chat_template: bool | None = None,
                 text_key: NestedKey = INSTRUCTION_KEY,
                 tokens_key: NestedKey = INSTRUCTION_TOKENS_KEY,
                 mask_key: NestedKey = INSTRUCTION_TOKENS_MASK_KEY) -> None:
        super().__init__()
        if (path is None) == (tokenizer is None):
            raise ValueError("CheckpointTokenizer: pass exactly one of path= and tokenizer=")
        self.hf = load_checkpoint_tokenizer(path) if tokenizer is None else tokenizer
        pad = self.hf.pad_token_id if self.hf.pad_token_id is not None else self.hf.eos_token_id
        if pad is None:
            raise ValueError(f"CheckpointTokenizer: the tokenizer of {path!r} has neither a pad "
                             f"nor an EOS token to pad with")
        self.pad_id = int(pad)
        if chat_template is None:
            chat_template = getattr(self.hf, "chat_template", None) is not None
        self.chat_template = bool(chat_template)
        self.max_len, self.truncate = int(max_len), bool(truncate)
        self.text_key, self.tokens_key, self.mask_key = text_key, tokens_key, mask_key
        self.in_keys = [text_key]
        self.out_keys = [tokens_key, mask_key]

    def ids(self, text: str) -> list[int]:
        """One instruction's ids in the checkpoint's prompt format (see the module docstring)."""
        if self.chat_template:
            out = self.hf.apply_chat_template([{"role": "user", "content": text}], tokenize=True,
                                              add_generation_prompt=False, return_dict=True)
            return list(out["input_ids"])
        return list(self.hf(text, add_special_tokens=True)["input_ids"])

    def encode(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens`` long ``[B, T_l]`` and ``mask`` bool ``[B, T_l]`` for ``B`` strings."""
        tokens = torch.full((len(texts), self.max_len), self.pad_id, dtype=torch.long)
        mask = torch.zeros(len(texts), self.max_len, dtype=torch.bool)
        for i, text in enumerate(texts):
            if not isinstance(text, str):
                raise TypeError(f"instruction {i}: expected str, got {type(text).__name__} "
                                f"{text!r}")
            row = self.ids(text)
            if len(row) > self.max_len:
                if not self.truncate:
                    raise ValueError(f"instruction {i} ({text!r}) is {len(row)} tokens of the "
                                     f"checkpoint's tokenizer, more than max_len={self.max_len}; "
                                     f"raise max_text_len or pass truncate=True")
                row = row[: self.max_len]
            tokens[i, : len(row)] = torch.tensor(row, dtype=torch.long)
            mask[i, : len(row)] = True
        return tokens, mask

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tokens = tensordict.get(self.tokens_key, None)
        if tokens is not None:
            if tensordict.get(self.mask_key, None) is None:
                tensordict.set(self.mask_key, tokens != self.pad_id)
            return tensordict
        if tensordict.get(self.text_key, None) is None:
            raise KeyError(f"no instruction: expected raw strings at {self.text_key!r} or tokens "
                           f"long [*B, T_l] at {self.tokens_key!r}")
        bs = tensordict.batch_size
        tok, mask = self.encode(instruction_strings(tensordict.get(self.text_key), bs,
                                                    self.text_key))
        tok, mask = tok.reshape(*bs, self.max_len), mask.reshape(*bs, self.max_len)  # [*B, T_l]
        if tensordict.device is not None:
            tok, mask = tok.to(tensordict.device), mask.to(tensordict.device)
        tensordict.set(self.tokens_key, tok)
        tensordict.set(self.mask_key, mask)
        return tensordict
