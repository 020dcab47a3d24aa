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
    return str(path)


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
