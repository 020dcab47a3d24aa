"""TactilePlugInGrasp-v1: the grasp height shows in the pads' imprint (and nowhere the policy
reads without touch); its expert reads no privileged key, inserts by touch and, touch zeroed,
jams where the plug is held off the socket's axis."""

import pytest
from torchrl.envs.utils import step_mdp

from ttp_rl import keys

pytestmark = pytest.mark.sim

GRASP_ID = "TactilePlugInGrasp-v1"


def _settled_coverage(env, seed: int) -> tuple[float, float]:
    """(the imprint's covered rows after the expert's settle steps, the privileged shift s)."""
    from ttp_rl.envs.experts.plug_in_grasp import GEL_PADS, PlugInGraspExpert, imprint_coverage

    env.set_seed(seed)
    td = env.reset()
    expert = PlugInGraspExpert()
    for _ in range(expert.settle):
        td = step_mdp(env.step(expert(td)))
    coverage, touched = imprint_coverage(td[GEL_PADS][None])
    assert bool(touched)
    return float(coverage), float(env.base_env.ms_env.grasp_shift[0])


def test_the_grasp_height_moves_the_imprint_and_the_expert_reads_only_observations():
    from ttp_rl.envs.experts.plug_in_grasp import PlugInGraspExpert
    from ttp_rl.envs.transforms import make_tactile_env

    expert = PlugInGraspExpert()
    privileged = {"plug_pose", "goal_pose", "grasp_shift"}
    assert not any(isinstance(k, tuple) and k[-1] in privileged for k in expert.in_keys)
    assert all(k == "is_init" or k[0] == keys.OBSERVATION_KEY for k in expert.in_keys)
    env = make_tactile_env(GRASP_ID, history_length=0)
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
    from ttp_rl.envs.experts.plug_in_grasp import PlugInGraspExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(GRASP_ID, history_length=0, max_episode_steps=60)
    try:
        outcomes = {}
        for blind in (False, True):
            env.set_seed(200)  # the plug held 3.1 mm high: 3.1 mm below the socket's axis
            expert = PlugInGraspExpert()
            policy = TouchZeroed(expert, touch_info=("pad_force",)) if blind else expert
            rollout = env.rollout(60, policy, break_when_any_done=True)
            outcomes[blind] = bool(rollout[-1]["next", keys.SUCCESS_KEY])
            assert abs(float(env.base_env.ms_env.grasp_shift[0]) - 3.06e-3) < 1e-4
    finally:
        env.close()
    assert outcomes == {False: True, True: False}


def test_an_episode_depends_on_its_seed_alone():
    """With the scene rebuilt at every reset, episode i of a seeded run equals that episode run
    first in a fresh env, and a second run of the same evaluation repeats every outcome."""
    import numpy as np

    from ttp_rl.envs.experts.plug_in_grasp import PlugInGraspExpert
    from ttp_rl.envs.transforms import make_tactile_env

    def run(seed: int, episodes: int) -> list[tuple]:
        env = make_tactile_env(GRASP_ID, history_length=0, reconfigure_on_reset=True,
                               max_episode_steps=40)
        try:
            env.set_seed(seed)
            out = []
            for _ in range(episodes):  # the env draws each next episode's seed itself
                ro = env.rollout(40, PlugInGraspExpert(), break_when_any_done=True)
                last = ro[-1]["next", keys.ENV_INFO_KEY]
                out.append((len(ro), bool(last["success"]), float(last["obj_to_goal_dist"]),
                            float(env.base_env.ms_env.grasp_shift[0])))
            return out
        finally:
            env.close()

    first = run(7, 2)
    assert run(7, 2) == first  # the same evaluation twice: identical outcomes
    second_seed = int(np.random.default_rng(7).integers(2**31))  # episode 1's seed
    assert run(second_seed, 1)[0] == first[1]  # episode 1 without episode 0 before it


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
    env = make_tactile_env(GRASP_ID, obs_mode="rgb", history_length=2, history_stride=2,
                           max_episode_steps=4, env_kwargs={"sensor_configs": {"width": 32,
                                                                                "height": 32}})
    try:
        td = env.reset()
        seen = td.select(*actor.in_keys, "is_init", strict=True)
        out = actor(seen)  # nothing else is there to read
        assert out[keys.ACTION_KEY].shape == (keys.ACTION_DIM,)
    finally:
        env.close()
