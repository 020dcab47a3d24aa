"""Steps sized to a wall-clock budget (ttp_rl/train/budget.py)."""

import logging

import pytest
import torch

from ttp_rl.train.budget import fit_steps, probe_seconds


def test_configured_steps_are_kept_where_they_fit():
    b = fit_steps(max_steps=600, budget_s=540, elapsed_s=100, step_s=0.5, eval_s=30)
    assert b.steps == b.requested_steps == 600 and "fit" in b.reason


def test_a_slow_machine_gets_fewer_steps_in_multiples():
    # 5 s/step: (540 - 100 - 60) * 0.95 = 361 s -> 72 steps -> 50
    b = fit_steps(max_steps=600, budget_s=540, elapsed_s=100, step_s=5.0, eval_s=60)
    assert b.steps == 50 and b.requested_steps == 600
    assert "5.00 s/step" in b.reason and "50 steps instead" in b.reason
    b = fit_steps(max_steps=600, budget_s=540, elapsed_s=100, step_s=1.0, eval_s=60)
    assert b.steps == 350  # 361 -> 350
    assert b.as_dict()["step_s"] == 1.0


def test_no_budget_and_a_too_small_budget(caplog):
    assert fit_steps(max_steps=7, budget_s=None, elapsed_s=0, step_s=1, eval_s=0).steps == 7
    with caplog.at_level(logging.WARNING):
        b = fit_steps(max_steps=600, budget_s=60, elapsed_s=50, step_s=5.0, eval_s=30)
    assert b.steps == 50 and "exceeded" in b.reason
    assert any("too small" in r.getMessage() for r in caplog.records)
    assert fit_steps(max_steps=20, budget_s=1, elapsed_s=5, step_s=1, eval_s=0).steps == 20
    with pytest.raises(ValueError, match="step_s"):
        fit_steps(max_steps=10, budget_s=10, elapsed_s=0, step_s=0.0, eval_s=0)


def test_probe_restores_the_rng_and_skips_the_warmup():
    calls = []
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    t = probe_seconds(lambda: calls.append(torch.rand(1)), warmup=2, repeats=3)
    assert len(calls) == 5 and t >= 0.0
    assert torch.equal(torch.rand(3), expected)  # the probe's draws left no trace
