"""The memory planner: counts on the meta device that match the real model and a real forward,
and the DDP / FSDP2 arithmetic."""

import json

import pytest
import torch

from ttp_rl.modules.config import get_config
from ttp_rl.train.plan import GB, count_model, main, plan_memory


@pytest.fixture(scope="module")
def tiny_count():
    return count_model(get_config("tiny"), dtype=torch.float32)


def _real_saved_bytes(batch_size: int) -> int:
    """Bytes of the storages autograd keeps for the backward in a real fp32 forward of the tiny
    loss, each once, parameters excluded (what the meta count must equal)."""
    from ttp_rl.modules.fake import make_fake_batch
    from ttp_rl.modules.policy import make_ttp_policy
    from ttp_rl.objectives.flow_matching import FlowMatchingLoss

    torch.manual_seed(0)
    policy = make_ttp_policy(get_config("tiny"), tokenize=False)
    loss = FlowMatchingLoss(policy)
    params = {p.untyped_storage().data_ptr() for p in policy.parameters()}
    storages: dict[int, int] = {}

    def pack(t):
        s = t.untyped_storage()
        if s.data_ptr() not in params:
            storages[s.data_ptr()] = s.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss(make_fake_batch(get_config("tiny"), batch_size))
    return sum(storages.values()), sum(p.numel() for p in policy.parameters())


def test_the_meta_count_matches_the_real_model_and_forward(tiny_count):
    real1, params = _real_saved_bytes(1)
    real2, _ = _real_saved_bytes(2)
    assert tiny_count.params == params
    per_sample, fixed = real2 - real1, 2 * real1 - real2
    assert tiny_count.activations == pytest.approx(per_sample, rel=0.05)  # 3% under, measured
    assert tiny_count.fixed == pytest.approx(fixed, rel=0.2)  # 14% over, measured
    assert 0 < tiny_count.activations_checkpointed < tiny_count.activations
    assert tiny_count.units == 2 * get_config("tiny").depth - 1  # the last block's KV only
    assert 0 < tiny_count.root_params < tiny_count.params


def test_the_strategies_arithmetic(tiny_count):
    p = tiny_count.params
    rows = {(r["strategy"], r["checkpointing"]): r
            for r in plan_memory(tiny_count, gpus=4, memory_gb=16, batch_per_gpu=8)}
    ddp = rows["DDP", False]
    assert (ddp["params"], ddp["grads"], ddp["optimizer"]) == pytest.approx((4 * p / GB, 4 * p / GB,
                                                                            8 * p / GB))
    fsdp = rows["FSDP2", False]
    assert fsdp["optimizer"] == pytest.approx(ddp["optimizer"] / 4)
    assert rows["FSDP2", True]["total"] < fsdp["total"] < ddp["total"]
    assert rows["DDP", True]["activations"] < ddp["activations"]
    assert rows["FSDP2", True]["largest_batch"] > fsdp["largest_batch"] > ddp["largest_batch"] > 8
    bigger = plan_memory(tiny_count, gpus=4, memory_gb=32, batch_per_gpu=8)
    assert bigger[0]["largest_batch"] > ddp["largest_batch"]
    with pytest.raises(ValueError, match="memory > headroom"):
        plan_memory(tiny_count, gpus=4, memory_gb=2, batch_per_gpu=8)


def test_the_command_line_prints_the_table_then_json(capsys):
    out = main(["model=tiny", "gpus=2", "memory_gb=16", "batch=4"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert json.loads(lines[-1])["count"]["params"] == out["count"]["params"]
    assert any(line.startswith("| FSDP2 | yes |") for line in lines)
    with pytest.raises(SystemExit, match="expected key=value"):
        main(["model", "gpus=2"])
