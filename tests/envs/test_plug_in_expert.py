"""The scripted touch expert on TactilePlugIn-v1 and the Collector-based evaluation (simulator)."""

import json

import pytest
import torch

from ttp_rl import keys

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("estimate_noise", [None, 1.0e-3])
def test_expert_succeeds_on_a_fixed_seed(estimate_noise):
    """The default expert, and one whose socket estimate is off by more than the clearance, so
    that the pins jam and it has to search by touch."""
    from ttp_rl.envs.experts.plug_in import PlugInExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("TactilePlugIn-v1", history_length=0)
    try:
        env.set_seed(4)
        kwargs = {} if estimate_noise is None else {"estimate_noise": estimate_noise}
        expert = PlugInExpert(seed=0, **kwargs)
        td = env.rollout(150, policy=expert, break_when_any_done=True)
        info = td["next", keys.ENV_INFO_KEY]
        assert bool(info["success"][-1])
        assert not info["fail"].any() and not info["action_clipped"].any()
        assert float(info["plug_socket_force"][0]) == 0.0  # the first step: no contact yet
        if estimate_noise is not None:  # it needed touch: the pins jammed before going in
            assert int(expert._state["tries"][0]) >= 1
            assert float(info["pad_force"][..., 1:].norm(dim=-1).sum(-1).max()) > expert.jam_shear
            assert float(info["plug_socket_force"].max()) > 1.0  # the jam pushes on the socket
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
