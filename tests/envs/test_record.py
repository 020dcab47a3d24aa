"""ttp_rl.envs.record: one expert episode to a rerun file, with the touch and the camera on
every step (simulator)."""

import json

import pytest

pytestmark = pytest.mark.sim


def test_record_writes_every_step_of_the_episode(tmp_path, capsys):
    from rerun.chunk import RrdReader

    from ttp_rl.envs.record import main

    out = tmp_path / "softhard.rrd"
    summary = main(["SoftHard", "--out", str(out), "--max-steps", "12", "--camera-size", "32"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == summary
    assert summary["steps"] == 12 and summary["policy"] == "expert"
    assert set(summary["metrics"]) == {"object_to_bin_dist", "peak_press_force", "stiffness"}
    steps: dict[str, set[int]] = {}
    for chunk in RrdReader(out).stream().collect().stream():
        seen = steps.setdefault(chunk.entity_path, set())
        if "step" in chunk.timeline_names:
            seen.update(int(v) for v in chunk.to_record_batch().column("step").to_pylist())
    logged = {path for path, s in steps.items() if s == set(range(12))}
    assert "/hands/measured/right" in logged, sorted(steps)  # the touch on the hand, every step
    assert "/camera/view0" in logged and "/metrics/success" in logged, sorted(steps)


def test_record_refuses_an_unknown_policy_or_split(tmp_path):
    from ttp_rl.envs.record import record_episode

    with pytest.raises(ValueError, match="policy must be one of"):
        record_episode("SoftHard", tmp_path / "x.rrd", policy="oracle")
    with pytest.raises(ValueError, match="no split 'test'"):
        record_episode("SoftHard", tmp_path / "x.rrd", split="test")
