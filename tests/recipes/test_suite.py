"""recipes/suite.py: a quick suite on a tiny task list, killed in the middle and started again,
recomputes nothing it had finished and writes its three files."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import suite  # noqa: E402


def _overrides(tmp_path):
    return ["suite.quick=true", "tasks=[PlugIn]", "policies=[expert,expert_blind,ttp]",
            "init=none", f"out_dir={tmp_path / 'suite'}", "threads=1",
            f"posttrain=['demos.cache_dir={tmp_path / 'cache'}']"]


def test_unknown_tasks_and_policies_are_refused_by_name():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(suite.CONFIG_DIR), version_base=None):
        with pytest.raises(SystemExit, match=r"\['Nope'\] have no config"):
            suite.task_names(compose("suite", overrides=["tasks=[PlugIn,Nope]"]))
        with pytest.raises(SystemExit, match=r"\['oracle'\] unknown"):
            suite.run(compose("suite", overrides=["policies=[expert,oracle]"]))
    from ttp_rl.envs.tasks import TASKS

    with initialize_config_dir(str(suite.CONFIG_DIR), version_base=None):
        every = suite.task_names(compose("suite"))
    assert every == sorted(n for n, (m, _) in TASKS.items() if m.startswith("ttp_rl.envs.tasks."))


@pytest.mark.sim
def test_a_cell_of_a_task_redesigned_or_a_default_changed_since_has_another_key(monkeypatch):
    import dataclasses

    from hydra import compose, initialize_config_dir

    from ttp_rl.envs import tasks
    from ttp_rl.suite.cells import Cell, cell_key

    cells = [Cell("PlugIn", "expert"), Cell("PlugIn", "ttp", 0)]
    real = tasks.get_task
    with initialize_config_dir(str(suite.CONFIG_DIR), version_base=None):
        cfg = compose("suite")

        def settings(cell, extra=()):
            return suite.cell_settings(cfg, cell, extra=list(extra), episodes=50, init="ckpt")

        now = {c: settings(c) for c in cells}
        assert all(s["task_revision"] == real("PlugIn").revision for s in now.values())
        monkeypatch.setattr(tasks, "get_task", lambda name: dataclasses.replace(
            real(name), revision=real(name).revision + 1))
        for c in cells:  # the task redesigned: the cached cell is refused, not reused
            assert cell_key(c, settings(c)) != cell_key(c, now[c])
        monkeypatch.setattr(tasks, "get_task", real)
        ttp = cells[1]
        logged = settings(ttp, ["log.backend=csv", "log.rerun=true"])
        assert logged["config"] == now[ttp]["config"]  # logging shapes no result
        other = settings(ttp, ["train.lr=3e-4"])  # what a changed default does too
        assert other["config"]["train"]["lr"] == 3e-4 and "run_dir" not in other["config"]
        assert other["config"] != now[ttp]["config"]
        # a switch added since, at the value of the runs before it: the cached cells still fit
        assert settings(ttp, ["train.accumulate=1", "train.activation_checkpointing=true"]) \
            == now[ttp]
        assert settings(ttp, ["train.accumulate=2"])["config"]["train"]["accumulate"] == 2


@pytest.mark.sim
@pytest.mark.slow
def test_a_killed_quick_suite_resumes_and_writes_its_report(tmp_path):
    out = tmp_path / "suite"
    env = {**os.environ, "TTP_RL_PROGRESS": "log"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "recipes" / "suite.py"),
                             *_overrides(tmp_path)], cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    finished = out / "PlugIn" / "expert_blind" / "cell.json"
    deadline = time.monotonic() + 600
    while not finished.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)  # in the middle of the post-training cell
    _, err = proc.communicate()
    assert finished.exists(), err.decode()[-3000:]
    assert not (out / "PlugIn" / "ttp-seed0" / "cell.json").exists()
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("PlugIn/*/cell.json")}
    assert len(stamps) == 2

    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(suite.CONFIG_DIR), version_base=None):
        partial = suite.run(compose("suite", overrides=[*_overrides(tmp_path),
                                                        "suite.report_only=true"]))
        assert not (out / "PlugIn" / "ttp-seed0" / "cell.json").exists()  # nothing computed
        assert partial["settings"]["cells"] == {"total": 3, "finished": 2,
                                                "missing": ["PlugIn/ttp-seed0"]}
        assert set(partial["tasks"]["PlugIn"]["policies"]) == {"expert", "expert_blind"}
        assert "**Incomplete: 2 of 3 cells finished**" in (out / "report.md").read_text()
        report = suite.run(compose("suite", overrides=_overrides(tmp_path)))
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # not recomputed
    assert (out / "PlugIn" / "ttp-seed0" / "cell.json").exists()
    for name in ("report.json", "report.md", "report.png"):
        assert (out / name).stat().st_size > 0
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["settings"]["quick"] is True and on_disk["settings"]["episodes"] == 1
    assert on_disk["settings"]["cells"]["missing"] == []
    assert "Incomplete" not in (out / "report.md").read_text()
    policies = report["tasks"]["PlugIn"]["policies"]
    assert set(policies) == {"expert", "expert_blind", "ttp"}
    assert policies["ttp"]["train_steps"] == [2]
    for body in policies.values():
        assert {"id", "ood"} <= set(body["splits"])
        assert body["splits"]["id"]["episodes"][0]["steps"] <= 24  # quick's episode length
    assert "| ttp |" in (out / "report.md").read_text()
