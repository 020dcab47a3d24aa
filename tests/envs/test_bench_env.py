"""benchmarks/bench_env.py runs and prints its JSON summary last (simulator, short)."""

import importlib.util
import json
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sim, pytest.mark.slow]

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_env.py"


def test_bench_env_prints_the_summary_last(capsys):
    spec = importlib.util.spec_from_file_location("bench_env", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    result = bench.main(["--steps", "30", "--repeats", "1", "--no-camera"])
    soft_hard = result["tasks"]["SoftHard"]
    assert soft_hard["env_id"] == "SoftHard-v1"
    assert soft_hard["tactile_steps_per_s"] > 0 and soft_hard["ratio"] > 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert json.loads(last) == result
    for key in (
        "plugcharger_steps_per_s",
        "tactile_plugin_steps_per_s",
        "ratio",
        "sensor_us_per_step",
        "wrapper_us_per_step",
    ):
        assert result[key] > 0, key
    assert result["ratio"] == pytest.approx(
        result["tactile_plugin_steps_per_s"] / result["plugcharger_steps_per_s"], rel=0.01
    )


def test_expert_actions_are_the_experts_controller_stream():
    """The replayed stream is the task's expert's: controller-sized, finite, and the hand moves
    (SoftHard's expert lowers the tcp toward the object from its rest height)."""
    import torch

    spec = importlib.util.spec_from_file_location("bench_env", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    actions = bench.expert_actions("SoftHard-v1", 25, 0)
    assert len(actions) == 25 and all(a.shape == (12,) for a in actions)  # pd_ee_pose + hand
    stack = torch.stack(actions)
    assert torch.isfinite(stack).all()
    assert stack[-1, 2] < stack[0, 2] - 0.05  # the tcp target came down
