"""TactilePlugIn-v1: the grasp height shows in the pads' imprint (and nowhere the policy
reads without touch); its expert reads no privileged key, inserts by touch and, touch zeroed,
jams where the plug is held off the socket's axis."""

import json

import pytest
import torch
from torchrl.envs.utils import step_mdp

from ttp_rl import keys

pytestmark = pytest.mark.sim

PLUG_IN_ID = "TactilePlugIn-v1"


def _settled_coverage(env, seed: int) -> tuple[float, float]:
    """(the imprint's covered rows after the expert's settle steps, the privileged shift s)."""
    from ttp_rl.envs.experts.plug_in import GEL_PADS, PlugInExpert, imprint_coverage

    env.set_seed(seed)
    td = env.reset()
    expert = PlugInExpert()
    for _ in range(expert.settle):
        td = step_mdp(env.step(expert(td)))
    coverage, touched = imprint_coverage(td[GEL_PADS][None])
    assert bool(touched)
    return float(coverage), float(env.base_env.ms_env.grasp_shift[0])


def test_the_grasp_height_moves_the_imprint_and_the_expert_reads_only_observations():
    from ttp_rl.envs.experts.plug_in import PlugInExpert
    from ttp_rl.envs.transforms import make_tactile_env

    expert = PlugInExpert()
    privileged = {"plug_pose", "goal_pose", "grasp_shift"}
    assert not any(isinstance(k, tuple) and k[-1] in privileged for k in expert.in_keys)
    assert all(k == "is_init" or k[0] == keys.OBSERVATION_KEY for k in expert.in_keys)
    env = make_tactile_env(PLUG_IN_ID, history_length=0)
    try:
        pairs = sorted(_settled_coverage(env, seed) for seed in (300, 301, 302, 303))
    finally:
        env.close()
    shifts = [s for _, s in pairs]
    assert max(shifts) - min(shifts) > 2e-3  # the draws differ by millimetres
    # more of the pads is covered the lower the plug's edge sits: coverage falls as s rises
    assert shifts == sorted(shifts, reverse=True)
    h0, h1, h2 = expert.height_fit
    for coverage, s in pairs:  # the fitted height is within the slots' clearance
        assert abs(h0 + coverage * (h1 + h2 * coverage) - s) < 5e-4


def test_the_expert_inserts_by_touch_and_jams_without_it():
    from ttp_rl.envs.evaluate import TouchZeroed
    from ttp_rl.envs.experts.plug_in import PlugInExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(PLUG_IN_ID, history_length=0, max_episode_steps=60)
    try:
        outcomes = {}
        for blind in (False, True):
            env.set_seed(200)  # the plug held 3.1 mm high: 3.1 mm below the socket's axis
            expert = PlugInExpert()
            policy = TouchZeroed(expert, touch_info=("pad_force",)) if blind else expert
            rollout = env.rollout(60, policy, break_when_any_done=True)
            outcomes[blind] = bool(rollout[-1]["next", keys.SUCCESS_KEY])
            assert abs(float(env.base_env.ms_env.grasp_shift[0]) - 3.06e-3) < 1e-4
    finally:
        env.close()
    assert outcomes == {False: True, True: False}


def test_an_evaluation_repeats_and_an_episode_depends_on_its_seed_alone():
    """Two runs of the same evaluation (``evaluate_task``, the CLI's; the scene rebuilt at
    every reset by default) give identical per-episode outcomes, and episode i run alone, from
    its own seed, gives the outcome it had after episodes 0..i-1."""
    from ttp_rl.envs.env import episode_seeds
    from ttp_rl.envs.evaluate import evaluate_task

    def rows(seed: int, episodes: int) -> list[dict]:
        report = evaluate_task(PLUG_IN_ID, policy="expert", episodes=episodes, seed=seed,
                               split="id", env_kwargs={"max_episode_steps": 40})
        return [{k: v for k, v in r.items() if k != "traj_id"}
                for r in report["splits"]["id"]["per_episode"]]

    first = rows(7, 3)
    assert [r["seed"] for r in first] == episode_seeds(7, 3)
    assert len({r["obj_to_goal_dist"] for r in first}) == 3  # three different episodes
    assert rows(7, 3) == first  # the same evaluation twice: identical outcomes
    assert rows(first[2]["seed"], 1) == [first[2]]  # episode 2 without episodes 0, 1 before it


def test_the_policys_inputs_carry_no_privileged_key():
    """The env actor a post-trained TTP runs as reads observation keys only (no object or goal
    pose, nothing under "info"), and acts on a TensorDict holding only those keys."""
    from ttp_rl.envs.actor import make_env_actor
    from ttp_rl.envs.transforms import make_tactile_env
    from ttp_rl.modules import get_config, make_ttp_policy
    from ttp_rl.spaces import EMBODIMENTS, Normalizer

    config = get_config("tiny", width=32, expert_width=16, depth=1, heads=2, image_size=32,
                        patch_size=8, num_denoise_steps=2, chunk=8, history=2)
    norms = [Normalizer(num_embodiments=len(EMBODIMENTS), dim=keys.ACTION_DIM) for _ in "sa"]
    for norm in norms:
        norm.fitted[:] = True  # identity
    actor = make_env_actor(make_ttp_policy(config), state_normalizer=norms[0],
                           action_normalizer=norms[1], chunk=8, replan_interval=4)
    flat = [k if isinstance(k, tuple) else (k,) for k in actor.in_keys]
    assert not any(k[0] == keys.ENV_INFO_KEY for k in flat)
    assert not any(name in k for k in flat for name in ("plug_pose", "goal_pose"))
    env = make_tactile_env(PLUG_IN_ID, obs_mode="rgb", history_length=2, history_stride=2,
                           max_episode_steps=4, env_kwargs={"sensor_configs": {"width": 32,
                                                                                "height": 32}})
    try:
        td = env.reset()
        seen = td.select(*actor.in_keys, "is_init", strict=True)
        out = actor(seen)  # nothing else is there to read
        assert out[keys.ACTION_KEY].shape == (keys.ACTION_DIM,)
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
