import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from ttp_rl import keys
from ttp_rl.modules.tokenizer import (
    BOS_ID,
    EOS_ID,
    InstructionTokenizer,
    detokenize,
    tokenize_instructions,
)


def test_round_trip_and_padding():
    texts = ["pick the cup", "wipe ü", ""]
    tokens, mask = tokenize_instructions(texts, 20)
    assert tokens.shape == mask.shape == (3, 20) and tokens.dtype == torch.long
    assert detokenize(tokens) == texts
    assert (tokens[:, 0] == BOS_ID).all()
    assert tokens[2, 1] == EOS_ID and mask[2].sum() == 2
    assert mask[0].sum() == len("pick the cup") + 2


def test_too_long_raises_unless_truncated():
    with pytest.raises(ValueError, match="instruction 1.*max_len=6"):
        tokenize_instructions(["ok", "far too long"], 6)
    tokens, _ = tokenize_instructions(["far too long"], 6, truncate=True)
    assert detokenize(tokens) == ["far "] and tokens[0, -1] == EOS_ID
    with pytest.raises(TypeError, match="list of strings"):
        tokenize_instructions("abc", 8)


def test_module_tokenizes_text_and_prefers_tokens():
    tok = InstructionTokenizer(max_len=16)
    td = TensorDict({keys.INSTRUCTION_KEY: NonTensorStack("a", "bc", batch_size=[2])}, [2])
    out = tok(td)
    assert out.get(keys.INSTRUCTION_TOKENS_KEY).shape == (2, 16)
    assert detokenize(out.get(keys.INSTRUCTION_TOKENS_KEY)) == ["a", "bc"]
    given = torch.tensor([[1, 9, 2, 0]] * 2)
    td = TensorDict({keys.INSTRUCTION_KEY: NonTensorStack("a", "bc", batch_size=[2]),
                     keys.INSTRUCTION_TOKENS_KEY: given}, [2])
    out = tok(td)
    assert torch.equal(out.get(keys.INSTRUCTION_TOKENS_KEY), given)
    assert out.get(keys.INSTRUCTION_TOKENS_MASK_KEY).tolist() == [[True, True, True, False]] * 2
    with pytest.raises(KeyError, match="language_instruction"):
        tok(TensorDict({}, [2]))
