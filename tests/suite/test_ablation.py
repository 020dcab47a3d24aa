"""The ablation report: per (variant, fraction) the mean over seeds with a t interval over
seeds, the paper's MPJPE quoted beside its rows, and a cell without test metrics refused."""

import pytest

from ttp_rl.envs.evaluate import mean_interval
from ttp_rl.suite.ablation import build_ablation_report


def _rec(variant, fraction, seed, mpjpe):
    test = {"mpjpe": mpjpe, "pa_mpjpe": 1.0, "mpjae": 0.1, "pa_mpjae": 0.2, "tactile_error": 0.05}
    return {"seed": seed, "wall_s": 10.0,
            "result": {"variant": variant, "fraction": fraction, "test": test, "steps": 600}}


def test_rows_are_means_over_seeds_in_the_papers_order():
    recs = [_rec("neither", 1.0, 0, 30.0), _rec("full", 1.0, 1, 22.0), _rec("full", 1.0, 0, 20.0),
            _rec("full", 0.1, 0, 40.0)]
    rows = build_ablation_report(recs, settings={})["rows"]
    assert [(r["variant"], r["fraction"]) for r in rows] == [("full", 0.1), ("full", 1.0),
                                                             ("neither", 1.0)]
    full = rows[1]
    assert full["seeds"] == [0, 1] and full["metrics"]["mpjpe"]["per_seed"] == [20.0, 22.0]
    assert {k: full["metrics"]["mpjpe"][k] for k in ("mean", "low", "high", "n")} == \
        mean_interval([20.0, 22.0])
    assert full["paper_mpjpe"] == 23.57 and rows[0]["paper_mpjpe"] == 33.19


def test_a_cell_without_test_metrics_is_named():
    bad = _rec("no_mpg", 1.0, 2, 1.0)
    bad["result"]["test"] = None
    with pytest.raises(KeyError, match="cell no_mpg @ 1.0, seed 2: no test metrics"):
        build_ablation_report([bad], settings={})
