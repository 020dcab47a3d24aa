"""Encoders and transformer layers: shapes, masking, and the packed schedule's equivalence."""

import pytest
import torch

from ttp_rl.modules.encoders import (
    ActionChunkEncoder,
    ImagePatchEncoder,
    StateEncoder,
    TactileChunkEncoder,
    TactileHistoryEncoder,
    TextEncoder,
    TimeEmbedding,
)
from ttp_rl.modules.transformer import (
    EXPERT_WEIGHTS,
    ExpertLayer,
    JointAttention,
    TransformerBlock,
    attention,
    attention_bias,
    expert_linear,
    packed_attention,
    packed_mask,
)


def test_encoder_shapes():
    img = ImagePatchEncoder(width=16, image_size=16, patch_size=4, num_views=2)
    assert img(torch.randint(0, 256, (3, 2, 3, 16, 16), dtype=torch.uint8)).shape == (3, 32, 16)
    assert TextEncoder(width=16, vocab_size=259, max_len=8)(torch.zeros(3, 5, dtype=torch.long)).shape == (3, 5, 16)
    st = StateEncoder(width=16, action_dim=200)
    assert st(torch.randn(3, 200), torch.ones(3, 200, dtype=torch.bool)).shape == (3, 1, 16)
    hist = TactileHistoryEncoder(width=16, history=4, num_hands=2, num_taxels=351)
    assert hist(torch.rand(3, 4, 2, 351), torch.ones(3, 2, dtype=torch.bool)).shape == (3, 4, 16)
    act = ActionChunkEncoder(width=16, chunk=6, action_dim=200)
    t = TimeEmbedding(width=16)(torch.rand(3))
    assert t.shape == (3, 16)
    assert act(torch.randn(3, 6, 200), t).shape == (3, 6, 16)
    tac = TactileChunkEncoder(width=16, chunk=6, num_hands=2, num_taxels=351)
    assert tac(torch.randn(3, 6, 2, 351), t, torch.ones(3, 2, dtype=torch.bool)).shape == (3, 6, 16)


def test_pooled_chunk_embedding_equals_the_mean_of_the_token_embeddings():
    """MPG's anchors pool the clean chunk before the affine encoders: the same numbers as
    pooling the K token embeddings (padded steps excluded, an all-padded chunk gives zeros)."""
    torch.manual_seed(0)
    t = TimeEmbedding(width=16)(torch.rand(3))
    is_pad = torch.zeros(3, 6, dtype=torch.bool)
    is_pad[1, 4:] = True
    is_pad[2] = True
    w = (~is_pad).float()
    weights = w / w.sum(1, keepdim=True).clamp_min(1.0)  # [B, K]
    avail = torch.tensor([[True, True], [True, False], [False, True]])
    act = ActionChunkEncoder(width=16, chunk=6, action_dim=200)
    tac = TactileChunkEncoder(width=16, chunk=6, num_hands=2, num_taxels=351)
    x_act, x_tac = torch.randn(3, 6, 200), torch.randn(3, 6, 2, 351)
    with torch.no_grad():
        ref_act = (act(x_act, t) * weights[..., None]).sum(1)
        ref_tac = (tac(x_tac, t, avail) * weights[..., None]).sum(1)
        torch.testing.assert_close(act.pooled(x_act, t, weights), ref_act)
        torch.testing.assert_close(tac.pooled(x_tac, t, avail, weights), ref_tac)
    assert ref_act[2].abs().max() == 0 and tac.pooled(x_tac, t, avail, weights)[2].abs().max() == 0


def test_masked_inputs_do_not_matter():
    st = StateEncoder(width=16, action_dim=200)
    mask = torch.zeros(2, 200, dtype=torch.bool)
    mask[:, :10] = True
    s = torch.randn(2, 200)
    s2 = s.clone()
    s2[:, 10:] = float("nan")  # unused dims may hold anything
    assert torch.equal(st(s, mask), st(s2, mask))
    tac = TactileChunkEncoder(width=16, chunk=3, num_hands=2, num_taxels=351)
    avail = torch.tensor([[True, False]])
    x = torch.randn(1, 3, 2, 351)
    x2 = x.clone()
    x2[:, :, 1] = 1e6  # the hand without a sensor
    tau = torch.randn(1, 16)  # a time embedding
    assert torch.equal(tac(x, tau, avail), tac(x2, tau, avail))
    assert not torch.equal(tac(x, tau, avail), tac(x, tau, torch.ones(1, 2, dtype=torch.bool)))


def test_expert_linear_is_per_expert_matmul():
    weight = torch.randn(3, 5, 7)
    x = torch.randn(3, 2, 4, 5)
    y = expert_linear(x, weight)
    for e in range(3):
        torch.testing.assert_close(y[e], x[e] @ weight[e])


class _Joint:
    """Two experts' layers run jointly: ``(xa, k, v, mask) -> xa``, as the experts' stream does."""

    def __init__(self, kv_heads):
        self.layers = [ExpertLayer(16, 4, kv_heads, 8, 32) for _ in range(2)]
        self.joint = JointAttention(4, kv_heads, 8)
        self.weights = tuple(torch.stack([getattr(layer, n) for layer in self.layers])
                             for n in EXPERT_WEIGHTS)

    def __call__(self, xa, k, v, mask, **kwargs):
        return self.joint(xa, self.weights, k, v, mask, **kwargs)


def _blocks(kv_heads):
    torch.manual_seed(0)
    q = TransformerBlock(24, 4, kv_heads, 8, 48)
    a = _Joint(kv_heads)
    return q, a


def _packed(qb, ab, xq, xa, mask):
    return packed_attention(qb, ab.joint, ab.weights, xq, xa, mask)


def test_packed_equals_query_then_answer_and_query_ignores_answer():
    for kv_heads in (4, 2):  # MHA and grouped-query attention
        qb, ab = _blocks(kv_heads)
        xq, xa = torch.randn(2, 7, 24), torch.randn(2, 2, 5, 16)
        qmask = torch.ones(2, 7, dtype=torch.bool)
        qmask[1, 5:] = False
        amask = torch.ones(2, 10, dtype=torch.bool)
        amask[0, [3, 4, 8, 9]] = False
        yq, (k, v) = qb(xq, qmask)
        assert k.shape == (2, kv_heads, 7, 8)
        ya = ab(xa, k, v, torch.cat([qmask, amask], 1))
        mask = packed_mask(qmask, amask)
        assert mask.shape == (2, 17, 17) and not mask[:, :7, 7:].any()
        pq, pa = _packed(qb, ab, xq, xa, mask)
        torch.testing.assert_close(pq, yq)
        torch.testing.assert_close(pa, ya)
        pq2, _ = _packed(qb, ab, xq, xa * 10 + 3, mask)
        torch.testing.assert_close(pq2, yq)  # the query never attends to the answer


def test_padded_answer_keys_are_not_attended():
    qb, ab = _blocks(4)
    xq, xa = torch.randn(1, 7, 24), torch.randn(2, 1, 5, 16)
    qmask = torch.ones(1, 7, dtype=torch.bool)
    amask = torch.ones(1, 10, dtype=torch.bool)
    amask[0, [4, 9]] = False  # step 4 of both experts is padding
    _, (k, v) = qb(xq, qmask)
    xa2 = xa.clone()
    xa2[:, :, 4] = 1e4
    keys = torch.cat([qmask, amask], 1)
    y, y2 = ab(xa, k, v, keys), ab(xa2, k, v, keys)
    torch.testing.assert_close(y[:, :, :4], y2[:, :, :4])


@pytest.mark.parametrize("grad", [False, True])  # fused kernel / explicit training path
def test_attention_bias_equals_bool_mask(grad):
    """The additive form of a key mask gives the same attention as the bool mask, and masked keys
    get no weight (their values do not matter)."""
    torch.manual_seed(0)
    q, k, v = torch.randn(2, 4, 3, 8), torch.randn(2, 2, 6, 8), torch.randn(2, 2, 6, 8)
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[1, 4:] = False
    bias = attention_bias(mask, torch.float32)
    assert bias.shape == (2, 6) and bias[0].eq(0).all() and bias[1, 4:].eq(float("-inf")).all()
    v2 = v.clone()
    v2[1, :, 4:] = 1e6
    with torch.set_grad_enabled(grad):
        out = attention(q, k, v, mask)
        torch.testing.assert_close(attention(q, k, v, bias), out)
        torch.testing.assert_close(attention(q, k, v2, bias), out)
        full = packed_mask(mask, torch.ones(2, 0, dtype=torch.bool))[:, :3]  # [B, Nq, Nk] rows
        torch.testing.assert_close(attention(q, k, v, attention_bias(full, torch.float32)), out)
    with pytest.raises(TypeError, match="must be bool"):
        attention_bias(bias, torch.float32)


def test_expert_block_writes_the_kv_buffer_in_place():
    """``write_at``: the answer's keys/values are written into the KV buffer's tail, with the same
    result as concatenating them (the sampler's cached schedule)."""
    qb, ab = _blocks(2)
    xq, xa = torch.randn(2, 7, 24), torch.randn(2, 2, 5, 16)
    qmask = torch.ones(2, 7, dtype=torch.bool)
    keys = torch.cat([qmask, torch.ones(2, 10, dtype=torch.bool)], 1)
    with torch.inference_mode():
        _, (k, v) = qb(xq, qmask)
        want = ab(xa, k, v, keys)
        kbuf, vbuf = torch.cat([k, torch.full_like(k[:, :, :1], 7.0).expand(-1, -1, 10, -1)], 2), \
            torch.cat([v, torch.full_like(v[:, :, :1], 7.0).expand(-1, -1, 10, -1)], 2)
        got = ab(xa, kbuf, vbuf, attention_bias(keys, torch.float32), write_at=7)
        _, ka, va = ab.joint.qkv(xa, ab.weights)
    torch.testing.assert_close(got, want)
    torch.testing.assert_close(kbuf[:, :, 7:], ka)
    torch.testing.assert_close(vbuf[:, :, 7:], va)
