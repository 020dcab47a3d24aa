"""The suite's report: each task's score with its interval (Wilson for success, Student-t for a
metric such as peeled_cm), pooled over seeds; task progress per category normalised by the
expert on the same episodes; the three files."""

import json

import pytest

from ttp_rl.envs.evaluate import mean_interval, wilson_interval
from ttp_rl.suite.report import build_report, markdown, write_report

TASKS = {"Pick": {"category": "fine-grained", "score": "success", "paper_task": "pick"},
         "Peel": {"category": "fine-grained", "score": "peeled_cm", "paper_task": "peel"}}


def _record(task, policy, seed, wins, cm=None, steps=None):
    rows = [{"traj_id": i, "seed": 1000 + i, "steps": 10, "success": bool(w)}
            for i, w in enumerate(wins)]
    for row, v in zip(rows, cm or ()):
        row["peeled_cm"] = v
    split = {"env_id": f"{task}-v1", "per_episode": rows}
    return {"task": task, "policy": policy, "seed": seed, "wall_s": 60.0,
            "result": {"report": {"splits": {"id": split, "ood": split}},
                       "train": None if steps is None else {"steps": steps}}}


def _records():
    return [
        _record("Pick", "expert", None, [1, 1, 1, 1]),
        _record("Pick", "ttp", 0, [1, 0, 1, 0], steps=300),
        _record("Pick", "ttp", 1, [1, 1, 0, 0], steps=300),
        _record("Peel", "expert", None, [0] * 4, cm=[30.0, 32.0, 34.0, 36.0]),
        _record("Peel", "ttp", 0, [0] * 4, cm=[3.0, 4.0, 5.0, 4.0], steps=300),
        _record("Peel", "ttp", 1, [0] * 4, cm=[2.0, 6.0, 4.0, 4.0], steps=300),
    ]


def test_scores_pool_seeds_with_the_right_interval():
    report = build_report(_records(), tasks=TASKS, settings={"seeds": [0, 1]})
    pick = report["tasks"]["Pick"]["policies"]["ttp"]
    assert pick["splits"]["id"]["score"] == wilson_interval(4, 8)  # both seeds' 8 episodes
    assert pick["train_steps"] == [300, 300] and pick["seeds"] == [0, 1]
    peel = report["tasks"]["Peel"]["policies"]["ttp"]["splits"]["id"]
    assert peel["score"] == mean_interval([3.0, 4.0, 5.0, 4.0, 2.0, 6.0, 4.0, 4.0])
    assert peel["success_rate"]["mean"] == 0.0 and len(peel["episodes"]) == 8
    assert peel["metrics"]["peeled_cm"]["mean"] == pytest.approx(4.0)


def test_progress_is_the_score_over_the_experts_averaged_over_the_category():
    report = build_report(_records(), tasks=TASKS, settings={})
    prog = report["categories"]["fine-grained"]["policies"]["ttp"]["id"]
    # Pick: 0.5 / 1.0; Peel: 4.0 / 33.0; the category's mean of the two
    assert prog["mean"] == pytest.approx((0.5 + 4.0 / 33.0) / 2)
    assert prog["low"] < prog["mean"] < prog["high"] and prog["tasks"] == ["Pick", "Peel"]
    expert = report["categories"]["fine-grained"]["policies"]["expert"]["id"]
    assert expert["mean"] == pytest.approx(1.0)
    # an expert that scored 0 cannot normalise: its task is left out and named so
    zero = [_record("Peel", "expert", None, [0] * 4, cm=[0.0] * 4) if r["task"] == "Peel"
            and r["policy"] == "expert" else r for r in _records()]
    left = build_report(zero, tasks=TASKS, settings={})["categories"]["fine-grained"]
    assert left["policies"]["ttp"]["id"]["tasks"] == ["Pick"]
    assert left["policies"]["ttp"]["id"]["mean"] == pytest.approx(0.5)
    # without the expert there is nothing to normalise by: no progress, not a made-up one
    alone = build_report([r for r in _records() if r["policy"] != "expert"], tasks=TASKS,
                         settings={})
    assert alone["categories"]["fine-grained"]["policies"]["ttp"]["id"] is None


def test_a_missing_score_names_the_cell_and_the_episodes():
    bad = [_record("Peel", "ttp", 0, [0, 0], cm=[1.0])]  # episode 1 has no peeled_cm
    with pytest.raises(KeyError, match=r"task Peel, policy ttp, split id: episode\(s\) \[1\]"):
        build_report(bad, tasks=TASKS, settings={})


def test_the_three_files(tmp_path):
    report = build_report(_records(), tasks=TASKS, settings={"seeds": [0, 1], "episodes": 4})
    paths = write_report(report, tmp_path)
    assert json.loads(paths["json"].read_text())["tasks"]["Pick"]["score"] == "success"
    md = paths["md"].read_text()
    assert "### Peel (fine-grained; peeled_cm, 95% Student-t)" in md
    assert "| ttp | 50% (22-78) | 50% (22-78) | 300, 300 | 1.0 min, 1.0 min |" in md
    assert "| fine-grained | ttp | 31% (12-50) | 31% (12-50) | 2 of 2: Pick, Peel |" in md
    assert md == markdown(report)
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and paths["png"].stat().st_size > 5000


def test_policies_are_paired_on_the_same_episodes():
    recs = _records() + [
        _record("Pick", "blind", 0, [0, 0, 1, 0], steps=300),
        _record("Pick", "blind", 1, [0, 1, 0, 0], steps=300),
        _record("Peel", "blind", 0, [0] * 4, cm=[1.0, 2.0, 3.0, 2.0], steps=300),
        _record("Peel", "blind", 1, [0] * 4, cm=[1.0, 4.0, 2.0, 2.0], steps=300)]
    report = build_report(recs, tasks=TASKS, settings={})
    pick = report["tasks"]["Pick"]["paired"]["ttp_vs_blind"]["id"]
    # ttp 1010 1100 vs blind 0010 0100: two episodes only ttp solved
    assert (pick["a_only"], pick["b_only"], pick["n"]) == (2, 0, 8)
    assert pick["mcnemar_p"] == pytest.approx(0.5) and "score_difference" not in pick
    peel = report["tasks"]["Peel"]["paired"]["ttp_vs_blind"]["ood"]
    assert peel["score_difference"] == mean_interval([2.0, 2.0, 2.0, 2.0, 1.0, 2.0, 2.0, 2.0])
    assert "- ttp vs blind, paired on the same episodes: ID: 2 episodes only ttp" in markdown(report)
    short = recs[:-1]  # Peel's blind lacks seed 1: not the same episodes
    with pytest.raises(ValueError, match="task Peel, ttp vs blind, split id: the two policies"):
        build_report(short, tasks=TASKS, settings={})
