"""scripts/compare_posttrain.py: the seeds x variants summary, paired per seed and pooled, and a
finished run is not run again."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("compare_posttrain",
                                                  ROOT / "scripts" / "compare_posttrain.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_run(folder: Path, outcomes: dict[str, list[bool]], *, steps: int = 300) -> None:
    """A run directory as recipes/posttrain.py leaves it (the parts the summary reads)."""
    from ttp_rl.envs.env import episode_seeds
    from ttp_rl.envs.evaluate import wilson_interval

    folder.mkdir(parents=True)
    n = len(outcomes["id"])
    seeds = episode_seeds(1000, n)
    splits = {split: {"env_id": f"Task-{split}", "success_rate": wilson_interval(sum(o), n),
                      "per_episode": [{"success": s, "seed": seed} for s, seed in zip(o, seeds)]}
              for split, o in outcomes.items()}
    (folder / "eval_policy.json").write_text(json.dumps({"seed": 1000, "episodes": n,
                                                         "splits": splits}))
    (folder / "metrics.json").write_text(json.dumps({
        "task": {"name": "PlugIn"}, "episodes_per_split": n, "eval_seed": 1000, "wall_s": 60.0,
        "expert_id_success": 1.0, "expert_ood_success": 1.0, "train": {"steps": steps}}))


def test_the_summary_pairs_every_seed_and_pools_them(tmp_path):
    script = _script()
    t, f = True, False
    runs = {  # variant -> seed -> split -> per-episode outcomes (4 episodes)
        "ttp": {0: {"id": [t, t, f, f], "ood": [t, f, f, f]},
                1: {"id": [t, t, t, f], "ood": [f, f, f, f]}},
        "blind": {0: {"id": [f, t, f, f], "ood": [t, f, f, f]},
                  1: {"id": [f, f, t, t], "ood": [f, t, f, f]}},
    }
    for variant, by_seed in runs.items():
        for seed, outcomes in by_seed.items():
            _write_run(script.run_dir(tmp_path, variant, seed), outcomes)
    summary = script.summarize(tmp_path, ["ttp", "blind"], [0, 1])
    ttp_id = summary["table"]["ttp"]["id"]
    assert [r["mean"] for r in ttp_id["per_seed"].values()] == [0.5, 0.75]
    assert ttp_id["over_seeds"]["mean"] == pytest.approx(0.625)
    assert ttp_id["over_seeds"]["std"] == pytest.approx(0.25 / 2**0.5)
    assert ttp_id["pooled"]["mean"] == pytest.approx(5 / 8) and ttp_id["pooled"]["n"] == 8
    paired = summary["paired"]["ttp_vs_blind"]["id"]
    # seed 0: episode 0 only ttp; seed 1: episodes 0, 1 only ttp, episode 3 only blind
    assert paired["per_seed"]["0"]["a_only"] == 1 and paired["per_seed"]["0"]["b_only"] == 0
    assert paired["per_seed"]["1"]["a_only"] == 2 and paired["per_seed"]["1"]["b_only"] == 1
    assert paired["pooled"] == {"a_only": 3, "b_only": 1, "mcnemar_p": pytest.approx(0.625)}
    assert summary["expert"] == {"id": 1.0, "ood": 1.0}
    table = script.markdown(summary)
    assert "| ttp | 50 (15-85), 75 (30-95) | 62.5 +- 17.7 |" in table
    assert "McNemar exact p = 0.625" in table


def test_runs_on_other_episodes_are_refused(tmp_path):
    script = _script()
    _write_run(script.run_dir(tmp_path, "ttp", 0), {"id": [True, False]})
    _write_run(script.run_dir(tmp_path, "blind", 0), {"id": [True, False]})
    blind = script.run_dir(tmp_path, "blind", 0) / "eval_policy.json"
    report = json.loads(blind.read_text())
    report["splits"]["id"]["per_episode"][1]["seed"] += 1
    blind.write_text(json.dumps(report))
    with pytest.raises(ValueError, match="episode 1: seeds"):
        script.summarize(tmp_path, ["ttp", "blind"], [0])


def test_a_finished_run_is_not_run_again(tmp_path):
    script = _script()
    folder = script.run_dir(tmp_path, "ttp", 3)
    _write_run(folder, {"id": [True]})
    before = (folder / "metrics.json").read_text()
    # an unknown override would fail the run: it is not started at all
    assert script.run_one(tmp_path, "PlugIn", "ttp", 3, init="auto", threads=None,
                          overrides=["no.such=key"]) == folder
    assert (folder / "metrics.json").read_text() == before
    assert not (folder / "posttrain.log").exists()
