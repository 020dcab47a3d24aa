"""recipes/posttrain.py: the generic post-training recipe on SoftHard (a tiny end-to-end run),
and its task config group."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import posttrain  # noqa: E402


def _compose(*overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(posttrain.CONFIG_DIR), version_base=None):
        return compose("posttrain", overrides=list(overrides))


def test_every_task_config_names_a_registered_task():
    from ttp_rl.envs.tasks import TASKS

    names = sorted(p.stem for p in (posttrain.CONFIG_DIR / "task").glob("*.yaml"))
    built_in = sorted(n for n, (module, _) in TASKS.items()
                      if module.startswith("ttp_rl.envs.tasks."))  # not the tests' throwaways
    assert names == built_in
    for name in names:
        cfg = _compose(f"task={name}")
        assert cfg.task.name == name and cfg.demos.episodes == cfg.task.demo_episodes
        assert cfg.eval.episodes_per_split == cfg.task.eval_episodes


def test_a_misspelt_override_gets_a_suggestion():
    from _config_check import check_overrides

    with pytest.raises(SystemExit, match="did you mean 'task.max_episode_steps'"):
        check_overrides(["task=SoftHard", "task.max_episode_step=3"],
                        posttrain.CONFIG_DIR / "posttrain.yaml")


@pytest.mark.sim
@pytest.mark.slow
def test_end_to_end_soft_hard(tmp_path):
    cfg = _compose("task=SoftHard", f"run_dir={tmp_path / 'run'}",
                   f"demos.cache_dir={tmp_path / 'demos'}", "demos.episodes=1", "train.steps=2",
                   "train.batch_size=4", "eval.episodes_per_split=1", "task.max_episode_steps=110",
                   "init=none", "eval.expert=false")
    m = posttrain.run(cfg)
    assert json.loads((tmp_path / "run" / "metrics.json").read_text()) == json.loads(json.dumps(m))
    assert m["task"]["name"] == "SoftHard" and m["episodes_per_split"] == 1
    assert 0.0 <= m["id_success"] <= 1.0 and 0.0 <= m["ood_success"] <= 1.0
    info = json.loads((Path(m["demos"]["path"]) / "meta" / "info.json").read_text())
    assert "franka_inspire" in json.dumps(info)  # the demos carry the task's embodiment
    report = json.loads((tmp_path / "run" / "eval_policy.json").read_text())
    assert set(report["splits"]) == {"id", "ood"}
    # the task's own metrics, per split with intervals, as the summary reports them
    from ttp_rl.envs.tasks import get_task

    assert m["metric"] == get_task("SoftHard").metrics[0] and m["expert_metrics"] is None
    for split in ("id", "ood"):
        assert m["metrics"][split] == report["splits"][split]["metrics"]
        assert set(m["metrics"][split][m["metric"]]) >= {"mean", "low", "high", "n"}
    # the run's final checkpoint is a policy the evaluation command runs on its own
    from ttp_rl.envs.evaluate import main

    again = main(["SoftHard-v1", "--policy", str(tmp_path / "run"), "--episodes", "1",
                  "--split", "ood"])
    assert again["policy"] == str(tmp_path / "run") and again["checkpoint"]["step"] == 2
    assert again["checkpoint"]["tactile"] is True and again["checkpoint"]["replan_interval"] == 12
    assert again["splits"]["ood"]["env_id"] == "SoftHardOOD-v1"
    assert again["splits"]["ood"]["per_episode"][0]["steps"] <= 110  # the run's episode length


@pytest.mark.slow
def test_your_own_robot_from_a_native_dataset_and_an_embodiment_file(tmp_path):
    """data.path + data.embodiment (a YAML file) + data.tactile: post-trained, not evaluated."""
    sys.path.insert(0, str(ROOT))
    from tests.data.native_lerobot import arm_hand_source

    src, eps, emb_file = arm_hand_source(tmp_path, lengths=(30, 34), name="test_recipe_arm")
    cfg = _compose(f"run_dir={tmp_path / 'run'}", f"data.path={src}",
                   f"data.embodiment={emb_file}", "+data.tactile.right=observation.tactile.grid",
                   "data.chunk=8", "data.history=2", "data.stride=2", "train.steps=3",
                   "train.batch_size=4", "init=none")
    m = posttrain.run(cfg)
    assert m["evaluated"] is False and m["train"]["steps"] == 3
    assert m["data"]["native"] == {"embodiment": str(emb_file),
                                   "tactile": {"right": "observation.tactile.grid"}}
    assert m["data"]["episodes"] == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text(emb_file.read_text().replace("dexhand_position", "dexhand_positon"))
    with pytest.raises(SystemExit, match=r"bad.yaml: fields\[1\]\.slot: unknown slot "
                                         r"'dexhand_positon'"):
        posttrain.run(_compose(f"run_dir={tmp_path / 'run2'}", f"data.path={src}",
                               f"data.embodiment={bad}", "train.steps=1", "init=none"))
