"""The scripted touch expert on TactilePlugIn-v1 and the Collector-based evaluation (simulator)."""

import json

import pytest
import torch

from ttp_rl import keys

pytestmark = pytest.mark.sim


def test_expert_succeeds_on_a_fixed_seed():
    from ttp_rl.envs.experts.plug_in import PlugInExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("TactilePlugIn-v1", history_length=0)
    try:
        env.set_seed(4)
        expert = PlugInExpert(seed=0)
        td = env.rollout(150, policy=expert, break_when_any_done=True)
        info = td["next", keys.ENV_INFO_KEY]
        assert bool(info["success"][-1])
        assert not info["fail"].any() and not info["action_clipped"].any()
        # it needed touch: the pins jammed at least once before going in
        assert int(expert._state["tries"][0]) >= 1
        assert float(info["pad_force"][..., 1:].norm(dim=-1).sum(-1).max()) > expert.jam_shear
        # the jam and the insertion push the plug against the socket
        assert float(info["plug_socket_force"].max()) > 1.0
        assert float(info["plug_socket_force"][0]) == 0.0  # the first step: no contact yet
    finally:
        env.close()


def test_evaluate_writes_json(tmp_path):
    from ttp_rl.envs.evaluate import evaluate_policy, mean_interval, wilson_interval
    from ttp_rl.envs.experts.plug_in import PlugInExpert

    out = tmp_path / "eval.json"
    report = evaluate_policy(lambda: PlugInExpert(seed=0), episodes=1, seed=8, out_path=out)
    data = json.loads(out.read_text())
    assert data == json.loads(json.dumps(report))
    for split in ("id", "ood"):
        s = data["splits"][split]
        assert s["success_rate"]["n"] == 1 and len(s["per_episode"]) == 1
        assert s["per_episode"][0]["success"] is True
        assert {"obj_to_goal_dist", "obj_to_goal_angle", "insertion_depth"} <= set(s["metrics"])
    w = wilson_interval(8, 10)
    assert 0.44 < w["low"] < 0.8 < w["high"] < 0.97
    m = mean_interval([1.0, 2.0, 3.0])
    assert m["mean"] == 2.0 and m["low"] < 2.0 < m["high"]
    assert torch.isfinite(torch.tensor([m["low"], m["high"]])).all()
