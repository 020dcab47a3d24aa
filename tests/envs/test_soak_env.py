"""benchmarks/soak_env.py: the simulator-fault soak, short (every registered task under
adversarial actions through a Collector: no NaN reaches an output, every fault is flagged)."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

SOAK = Path(__file__).resolve().parents[2] / "benchmarks" / "soak_env.py"


def _soak_module():
    spec = importlib.util.spec_from_file_location("soak_env", SOAK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_schedules_are_what_they_say():
    """Each schedule of the adversarial policy, run alone (no simulator)."""
    soak = _soak_module()
    low, high = torch.tensor([-2.0, -1.0, 0.0]), torch.tensor([2.0, 1.0, 0.5])
    policy = soak.AdversarialPolicy(low, high, seed=0)
    seen = {kind: [] for kind in soak.SCHEDULES}
    for _ in range(3000):
        a = policy.next_action()
        seen[policy.kind].append(a)
    lo, hi = low.numpy(), high.numpy()
    for kind, actions in seen.items():
        a = np.stack(actions)  # [n, 3]
        assert len(a) > 300, kind
        finite = np.isfinite(a).all(-1)
        inside = finite & ((a >= lo) & (a <= hi)).all(-1)
        if kind == "uniform":
            assert inside.all()
        elif kind == "huge":
            assert finite.all() and (np.abs(a).max(-1) >= 1e3).all()
        elif kind == "nonfinite":
            assert 0.5 < (~finite).mean() < 0.9 and np.isnan(a).any() and np.isinf(a).any()
        elif kind == "bang_bang":
            assert ((a == lo) | (a == hi)).all()
        else:  # spiky: mostly within the limits, sometimes far outside
            assert 0.8 < inside.mean() < 0.99 and np.abs(a).max() > 10 * np.abs(hi).max()
    assert policy.counts == {kind: len(v) for kind, v in seen.items()}
    assert not any(math.isnan(x) for x in soak.AdversarialPolicy(low, high, 0)._uniform())


@pytest.mark.sim
@pytest.mark.slow
def test_quick_soak_leaks_no_nan_and_flags_every_fault(capsys):
    from ttp_rl.envs.tasks import TASKS

    soak = _soak_module()
    result = soak.main(["--quick"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == result
    assert set(result["tasks"]) == set(TASKS)  # every registered task
    assert result["collector_completed"], result
    assert result["nans_leaked_total"] == 0, result
    assert result["untruncated_blowups_total"] == 0 and result["unflagged_runaways_total"] == 0
    for name, row in result["tasks"].items():
        assert row["completed"] and row["error"] is None and row["steps"] >= 300, (name, row)
        assert row["nans_leaked"] == 0 and not row["leaked_keys"], (name, row)
        # the NaN and the huge actions were sent, and every one of them was flagged
        assert row["faults"]["action_nonfinite"] > 0 and row["faults"]["action_clipped"] > 0
        assert row["flags_missed"] == {"action_clipped": 0, "action_nonfinite": 0}, (name, row)
        assert row["nonfinite_action_truncations"] > 0, (name, row)
        assert row["truncated_blowups"] == row["faults"]["physics_unstable"], (name, row)
        assert row["episodes"] > 1 and all(n > 0 for n in row["schedules"].values()), (name, row)
        assert row["max_abs_state"] < soak.RUNAWAY_STATE, (name, row)
