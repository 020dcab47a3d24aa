"""Paired comparison of two evaluation reports (McNemar's exact test on the same episodes)."""

import json

import pytest

from ttp_rl.envs.compare import compare_reports, main, mcnemar_exact


def _report(policy, outcomes, seed=0, env_id="X-v1", cm=None):
    rows = [{"success": bool(o), "steps": 10, "seed": seed * 100 + i}
            for i, o in enumerate(outcomes)]
    for row, v in zip(rows, cm or ()):
        row["peeled_cm"] = v
    return {"policy": policy, "seed": seed, "episodes": len(rows),
            "splits": {"id": {"env_id": env_id, "per_episode": rows}}}


def test_mcnemar_exact_matches_the_binomial_test():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(5, 5) == 1.0
    # 10 discordant pairs all one way: 2 * 0.5**10
    assert mcnemar_exact(10, 0) == pytest.approx(2 * 0.5**10)
    # 8 vs 2: 2 * P(X <= 2), X ~ Bin(10, 1/2) = 2 * 56 / 1024
    assert mcnemar_exact(8, 2) == pytest.approx(112 / 1024)
    with pytest.raises(ValueError, match=">= 0"):
        mcnemar_exact(-1, 2)


def test_reports_pair_by_episode_and_refuse_different_episodes(tmp_path, capsys):
    a = _report("ttp", [1, 1, 1, 0, 1, 1])
    b = _report("blind", [1, 0, 0, 0, 1, 0])
    out = compare_reports(a, b)["splits"]["id"]
    assert (out["a_successes"], out["b_successes"], out["a_only"], out["b_only"]) == (5, 2, 3, 0)
    assert out["difference"] == pytest.approx(0.5) and out["mcnemar_p"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="seed 0 vs 1"):
        compare_reports(a, _report("blind", [1] * 6, seed=1))
    with pytest.raises(ValueError, match="env ids"):
        compare_reports(a, _report("blind", [1] * 6, env_id="Y-v1"))
    pa, pb = tmp_path / "a.json", tmp_path / "b.json"
    pa.write_text(json.dumps(a))
    pb.write_text(json.dumps(b))
    main([str(pa), str(pb)])
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["splits"]["id"]["a_only"] == 3 and last["policies"] == ["ttp", "blind"]


def test_a_metric_both_reports_carry_is_compared_pair_by_pair():
    """Peeling's cm peeled: the paired difference's mean and its t interval over episodes."""
    a = _report("ttp", [0, 0, 0, 0], cm=[10.0, 12.0, 9.0, 11.0])
    b = _report("blind", [0, 0, 0, 0], cm=[1.0, 2.0, 1.0, 0.0])
    out = compare_reports(a, b)["splits"]["id"]["metrics"]
    assert set(out) == {"peeled_cm"}  # not steps, seeds or success
    d = out["peeled_cm"]["difference"]
    assert (out["peeled_cm"]["a_mean"], out["peeled_cm"]["b_mean"]) == (10.5, 1.0)
    # differences 9, 10, 8, 11: mean 9.5, sd 1.291, t(0.975, 3) = 3.182
    assert d["mean"] == pytest.approx(9.5) and d["n"] == 4
    assert d["high"] - d["mean"] == pytest.approx(3.182446 * 1.290994 / 2, rel=1e-5)
    # a metric only one report has is left out, not compared with zeros
    assert compare_reports(a, _report("blind", [0, 0, 0, 0]))["splits"]["id"]["metrics"] == {}
