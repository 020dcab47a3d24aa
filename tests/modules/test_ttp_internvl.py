"""The InternVL-3.5 adapter on a tiny random InternVL config saved to a temp dir (no download)."""

import pytest
import torch

from ttp_rl import keys
from ttp_rl.modules import make_fake_batch, make_ttp_policy
from ttp_rl.modules.internvl import InternVLUnderstanding
from ttp_rl.objectives import FlowMatchingLoss

transformers = pytest.importorskip("transformers")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    cfg = transformers.InternVLConfig(
        vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                           num_attention_heads=2, image_size=[56, 56], patch_size=[14, 14]),
        text_config=dict(model_type="qwen3", hidden_size=64, intermediate_size=128,
                         num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2,
                         head_dim=16, vocab_size=300),
        image_seq_length=4)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("internvl_tiny")
    transformers.InternVLModel(cfg).save_pretrained(path)
    _tokenizer().save_pretrained(path)  # built here: nothing from a hub
    return str(path)


WORDS = "grasp lift place push the a red blue cube box cylinder with left right hand".split()


def _tokenizer():
    """A word-level tokenizer of WORDS (ids < the tiny config's vocabulary of 300)."""
    from tokenizers import Tokenizer, models, pre_tokenizers

    vocab = {w: i for i, w in enumerate(["<pad>", "<s>", "</s>", "<unk>", *WORDS])}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return transformers.PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>",
                                                bos_token="<s>", eos_token="</s>",
                                                unk_token="<unk>")


def test_adapter_loads_and_encodes(checkpoint):
    vlm = InternVLUnderstanding.from_pretrained(checkpoint, num_views=1)
    assert (vlm.width, vlm.depth, vlm.kv_heads, vlm.head_dim) == (64, 2, 2, 16)
    images = torch.randint(0, 256, (3, 1, 3, 16, 16), dtype=torch.uint8)
    tokens = torch.randint(3, 259, (3, 5))
    mask = torch.ones(3, 5, dtype=torch.bool)
    extra = torch.randn(3, 2, 64)
    k, v, kmask = vlm(images, tokens, mask, extra, torch.ones(3, 2, dtype=torch.bool))
    assert k.shape == v.shape == (3, 2, 2, 4 + 5 + 2, 16)  # [B, depth, H_kv, N_q, D]
    assert kmask.shape == (3, 11)


def test_policy_with_internvl_samples_and_trains(checkpoint, micro_factory):
    cfg = micro_factory(understanding="internvl", vlm_path=checkpoint, heads=4, expert_width=32)
    torch.manual_seed(0)
    policy = make_ttp_policy(cfg)
    td = make_fake_batch(cfg, 2, targets=False, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        torch.manual_seed(1)
        a = policy(td.clone()).get(keys.ACTION_SAMPLE_KEY)
        policy.sampler.use_cache = False
        torch.manual_seed(1)
        b = policy(td.clone()).get(keys.ACTION_SAMPLE_KEY)
    assert a.shape == (2, cfg.chunk, 200)
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    out = FlowMatchingLoss(policy)(make_fake_batch(cfg, 2))
    (out["loss_action"] + out["loss_tactile"]).backward()
    assert "image_encoder" not in policy.encoders  # InternVL embeds the images itself
    grads = [p.grad for p in policy.understanding.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no InternVL checkpoint"):
        InternVLUnderstanding.from_pretrained(str(tmp_path / "nope"))


def test_the_policy_tokenizes_with_the_checkpoints_own_tokenizer(checkpoint, micro_factory):
    from tensordict import NonTensorStack

    from ttp_rl.modules.checkpoint_tokenizer import CheckpointTokenizer

    cfg = micro_factory(understanding="internvl", vlm_path=checkpoint, heads=4, expert_width=32)
    policy = make_ttp_policy(cfg)
    assert isinstance(policy.tokenizer, CheckpointTokenizer)
    td = make_fake_batch(cfg, 2, targets=False, generator=torch.Generator().manual_seed(0))
    del td[keys.INSTRUCTION_TOKENS_KEY], td[keys.INSTRUCTION_TOKENS_MASK_KEY]
    texts = ["grasp the red cube", "lift the blue box with the left hand"]
    td.set(keys.INSTRUCTION_KEY, NonTensorStack.from_list(texts))
    out = policy.tokenizer(td.clone())
    hf = transformers.AutoTokenizer.from_pretrained(checkpoint, local_files_only=True)
    for row, mask, text in zip(out.get(keys.INSTRUCTION_TOKENS_KEY),
                               out.get(keys.INSTRUCTION_TOKENS_MASK_KEY), texts, strict=True):
        ids = hf(text)["input_ids"]
        assert row[: len(ids)].tolist() == ids and mask.sum() == len(ids)
        assert (row[len(ids):] == hf.pad_token_id).all()  # right padded with its pad id
    with torch.no_grad():
        assert policy(td).get(keys.ACTION_SAMPLE_KEY).shape == (2, cfg.chunk, 200)
    with pytest.raises(ValueError, match=r"instruction 0 \('grasp grasp"):
        CheckpointTokenizer(path=checkpoint, max_len=3).encode(["grasp grasp grasp grasp"])


def test_the_checkpoints_chat_template_is_its_prompt_format(checkpoint):
    from ttp_rl.modules.checkpoint_tokenizer import CheckpointTokenizer

    hf = _tokenizer()
    hf.chat_template = "{% for m in messages %}<s>{{ m['content'] }}</s>{% endfor %}"
    tok = CheckpointTokenizer(tokenizer=hf, max_len=16)
    assert tok.chat_template
    tokens, mask = tok.encode(["push the box"])
    assert tokens[0, : int(mask.sum())].tolist() == hf.apply_chat_template(
        [{"role": "user", "content": "push the box"}], tokenize=True, return_dict=True)["input_ids"]


def test_a_checkpoint_without_its_tokenizer_is_refused(checkpoint, micro_factory, tmp_path):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(checkpoint, bare, ignore=shutil.ignore_patterns("tokenizer*",
                                                                    "special_tokens*"))
    cfg = micro_factory(understanding="internvl", vlm_path=str(bare), heads=4, expert_width=32)
    with pytest.raises(FileNotFoundError, match="no tokenizer .* tokenize=False"):
        make_ttp_policy(cfg)
    assert make_ttp_policy(cfg, tokenize=False).tokenizer is None  # pre-tokenized input


def test_the_answer_is_rotated_as_the_language_model_rotates(checkpoint, micro_factory):
    """The experts' queries and keys get the checkpoint's own RoPE at the positions after the
    query (and the built-in backbone, whose keys have no RoPE, gets none)."""
    from transformers.models.qwen3.modeling_qwen3 import apply_rotary_pos_emb

    from ttp_rl.modules.transformer import _rotate

    cfg = micro_factory(understanding="internvl", vlm_path=checkpoint, heads=4, expert_width=32)
    policy = make_ttp_policy(cfg)
    assert make_ttp_policy(micro_factory()).experts.rotary is None
    backbone = policy.understanding.module
    n, offset = 6, 11
    cos, sin = policy.experts.rotary(n, offset, dtype=torch.float32, device=torch.device("cpu"))
    assert cos.shape == sin.shape == (n, backbone.head_dim)
    lm = backbone.model.language_model
    q, k = torch.randn(2, 1, 4, n, backbone.head_dim).unbind(0)  # [1, H, n, D]
    ref_cos, ref_sin = lm.rotary_emb(q, torch.arange(offset, offset + n)[None])
    want_q, want_k = apply_rotary_pos_emb(q, k, ref_cos, ref_sin)
    torch.testing.assert_close(_rotate(q, cos, sin), want_q)
    torch.testing.assert_close(_rotate(k, cos, sin), want_k)
    # rotated this way, a query-key logit depends on their offset alone
    a, b = policy.experts.rotary(2, 40, dtype=torch.float32, device=torch.device("cpu"))
    c, d = policy.experts.rotary(2, 90, dtype=torch.float32, device=torch.device("cpu"))
    x, y = torch.randn(2, backbone.head_dim).unbind(0)
    near = (_rotate(x, a[1], b[1]) * _rotate(y, a[0], b[0])).sum()
    far = (_rotate(x, c[1], d[1]) * _rotate(y, c[0], d[0])).sum()
    torch.testing.assert_close(near, far, rtol=1e-4, atol=1e-4)
