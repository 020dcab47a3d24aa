"""ManiSkillTactileEnv: specs, rollouts, vectorisation, determinism and faults (simulator)."""

import pytest
import torch
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from ttp_rl import keys

GEL = keys.tactile_native_key("gel_pads")  # the gel pads' native reading

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    from ttp_rl.envs import ManiSkillTactileEnv

    e = ManiSkillTactileEnv("TactilePlugIn-v1")
    yield e
    e.close()


@pytest.fixture(scope="module")
def fast_env():
    """The env with its own step path on tensordict's internals (``fast_step=True``)."""
    from ttp_rl.envs import ManiSkillTactileEnv

    e = ManiSkillTactileEnv("TactilePlugIn-v1", fast_step=True)
    yield e
    e.close()


def test_fast_step_rollout_equals_the_public_path(env, fast_env):
    """The same seeded rollout through TorchRL's public step path and through ``fast_step``:
    the same keys, shapes, dtypes and values at every step."""
    outs = []
    for e in (env, fast_env):
        e.set_seed(11)
        actions = torch.Generator().manual_seed(0)
        td, steps = e.reset(), []
        for _ in range(6):
            a = torch.rand(e._low.shape, generator=actions) * (e._high - e._low) + e._low
            out, td = e.step_and_maybe_reset(td.set(keys.ACTION_KEY, a))
            steps.append(_leaves(out))
        outs.append(steps)
    for got, want in zip(*outs, strict=True):
        _assert_same_leaves(got, want)


def _hold_action(env) -> torch.Tensor:
    """The native pd_ee_pose action that keeps the tcp where the controller has it now."""
    from ttp_rl.envs.transforms import unified_to_native_action

    return unified_to_native_action(env.native_state()[None], control_mode="pd_ee_pose")[0]


def test_check_env_specs(env):
    check_env_specs(env)


def test_keys_and_shapes(env):
    td = env.reset()
    assert td[keys.STATE_KEY].shape == (keys.ACTION_DIM,)
    assert td[keys.STATE_MASK_KEY].sum() == env.embodiment.native_dim
    assert td[keys.TACTILE_KEY].shape == (keys.NUM_HANDS, keys.NUM_TAXELS)
    assert td[GEL].shape == (2, 16, 12)
    assert td[keys.INSTRUCTION_KEY] == "insert the plug into the socket"
    assert int(td[keys.EMBODIMENT_KEY]) == 3  # franka_gripper


def test_random_policy_rollout(env):
    env.set_seed(1)
    td = env.rollout(15, break_when_any_done=False)
    assert td.batch_size == (15,)
    info = td["next", keys.ENV_INFO_KEY]
    assert not info["action_clipped"].any()  # random actions are drawn inside the spec
    assert torch.isfinite(td["next", keys.STATE_KEY]).all() or info["physics_unstable"].any()


def test_deterministic_for_a_seed(env):
    outs = []
    for _ in range(2):
        env.set_seed(7)
        td = env.reset()
        actions = [_hold_action(env) for _ in range(1)] * 5
        states = []
        for a in actions:
            td = env.step(td.set(keys.ACTION_KEY, a))["next"]
            states.append(td[keys.STATE_KEY].clone())
        second = env.reset()["info", "goal_pose"].clone()  # the next episode, too
        outs.append((td["info", "goal_pose"].clone(), torch.stack(states), second))
    assert all(torch.equal(a, b) for a, b in zip(outs[0], outs[1]))
    env.set_seed(8)
    env.reset()
    assert not torch.equal(env.ms_env.get_info()["goal_pose"], outs[0][0])


def test_reconfigure_on_reset_makes_an_episode_depend_on_its_seed_alone():
    """With ``reconfigure_on_reset`` the expert's episode (grasp included: contact starts at
    the first step) is bit-identical whatever ran in the env before it."""
    from ttp_rl.envs.experts.plug_in import PlugInExpert
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env("TactilePlugIn-v1", history_length=0, reconfigure_on_reset=True)

    def episode(seed: int, steps: int = 30) -> torch.Tensor:  # [steps, 200 + P*H*W]
        env.set_seed(seed)
        td, policy, rows = env.reset(), PlugInExpert(seed=0), []
        for _ in range(steps):
            td = env.step(policy(td))["next"]
            rows.append(torch.cat([td[keys.STATE_KEY], td[GEL].flatten()]))
        return torch.stack(rows)

    try:
        first, _, again = episode(3), episode(5), episode(3)
    finally:
        env.close()
    assert first[-1, 200:].abs().sum() > 0  # the pads touch the plug by then
    assert torch.equal(first, again)


def test_out_of_bounds_action_is_clipped_and_counted(env):
    env.set_seed(0)
    td = env.reset()
    a = _hold_action(env)
    a[0] = 5.0  # the controller's position range is [-2, 2] m
    nxt = env.step(td.set(keys.ACTION_KEY, a))["next"]
    assert bool(nxt[keys.ACTION_CLIPPED_KEY]) and int(nxt[keys.ACTION_CLIP_COUNT_KEY]) == 1
    nxt = env.step(nxt.set(keys.ACTION_KEY, _hold_action(env)))["next"]
    assert not bool(nxt[keys.ACTION_CLIPPED_KEY]) and int(nxt[keys.ACTION_CLIP_COUNT_KEY]) == 1


def test_nonfinite_action_is_not_sent_and_ends_the_episode(env):
    env.set_seed(0)
    td = env.reset()
    hold = _hold_action(env)
    for _ in range(3):
        td = env.step(td.set(keys.ACTION_KEY, hold))["next"]
    before = env.native_state()
    bad = hold.clone()
    bad[2] = float("nan")
    for i in range(env.max_nonfinite_actions):
        td = env.step(td.set(keys.ACTION_KEY, bad))["next"]
        assert bool(td[keys.ACTION_NONFINITE_KEY])
        assert torch.isfinite(td[keys.STATE_KEY]).all()
        assert bool(td["truncated"]) == (i == env.max_nonfinite_actions - 1)
    assert (env.native_state()[7:10] - before[7:10]).abs().max() < 5e-3  # the robot held


def test_physics_blow_up_truncates_and_recovers(env):
    env.set_seed(0)
    td = env.reset()
    env.ms_env.charger.set_linear_velocity(torch.full((1, 3), float("nan")))
    td = env.step(td.set(keys.ACTION_KEY, _hold_action(env)))["next"]
    assert bool(td[keys.PHYSICS_UNSTABLE_KEY]) and bool(td["truncated"]) and bool(td["done"])
    assert torch.isfinite(td[keys.STATE_KEY]).all()  # the last finite observation
    _assert_all_finite(td)  # its info too (the last sane step's), and a reward of 0
    assert float(td["reward"]) == 0.0 and not bool(td["terminated"])
    td = env.reset()
    td = env.step(td.set(keys.ACTION_KEY, _hold_action(env)))["next"]
    assert not bool(td[keys.PHYSICS_UNSTABLE_KEY])
    assert torch.isfinite(td["info", "plug_pose"]).all()


def _assert_all_finite(td):
    for key, value in td.items(include_nested=True, leaves_only=True):
        if isinstance(value, torch.Tensor) and value.dtype.is_floating_point:
            assert torch.isfinite(value).all(), key


def test_finite_runaway_truncates_and_repeats_the_last_sane_step(env):
    """A blow-up that stays finite (a body at 1e5 m/s: PhysicsGuard) is flagged and truncates;
    the observation and info repeat the step before, the next reset rebuilds the scene."""
    env.set_seed(0)
    td = env.reset()
    before = env.step(td.set(keys.ACTION_KEY, _hold_action(env)))["next"]
    env.ms_env.charger.set_linear_velocity(torch.full((1, 3), 1e5))
    td = env.step(before.clone().set(keys.ACTION_KEY, _hold_action(env)))["next"]
    assert bool(td[keys.PHYSICS_UNSTABLE_KEY]) and bool(td["truncated"]) and bool(td["done"])
    assert torch.equal(td[keys.STATE_KEY], before[keys.STATE_KEY])
    assert torch.equal(td["info", "plug_pose"], before["info", "plug_pose"])
    assert float(td["reward"]) == 0.0
    td = env.reset()
    td = env.step(td.set(keys.ACTION_KEY, _hold_action(env)))["next"]
    assert not bool(td[keys.PHYSICS_UNSTABLE_KEY])
    _assert_all_finite(td)


def test_physics_guard_names_the_runaway(env):
    from ttp_rl.envs.physics_guard import PhysicsGuard

    env.set_seed(0)
    env.reset()
    guard = PhysicsGuard()
    guard.bind(env.ms_env)
    assert guard.fault() is None
    qpos = env.ms_env.agent.robot.get_qpos().clone()
    qpos[0, 0] = 10.0  # far past the joint's limit (2.9 rad)
    env.ms_env.agent.robot.set_qpos(qpos)
    assert "joint 0 at 10" in guard.fault()
    with pytest.raises(ValueError, match="max_speed"):
        PhysicsGuard(max_speed=0.0)


def test_serial_env_vectorises():
    from ttp_rl.envs import ManiSkillTactileEnv

    penv = SerialEnv(2, lambda: ManiSkillTactileEnv("TactilePlugIn-v1"))
    try:
        penv.set_seed(3)
        td = penv.rollout(3, break_when_any_done=False)
        assert td.batch_size == (2, 3)
        goals = td["next", "info", "goal_pose"][:, 0]
        assert not torch.equal(goals[0], goals[1])  # the two envs got different seeds
    finally:
        penv.close()


def test_ood_variant_renders_the_socket_black():
    import gymnasium as gym
    import sapien

    from ttp_rl.envs.tasks import task_module

    task_module("TactilePlugInOOD-v1")
    e = gym.make("TactilePlugInOOD-v1", num_envs=1, sim_backend="physx_cpu", render_backend="cpu")
    try:
        e.reset(seed=0)
        comps = e.unwrapped.receptacle._objs[0].components
        body = next(c for c in comps if isinstance(c, sapien.render.RenderBodyComponent))
        colors = [p.material.base_color[:3] for s in body.render_shapes for p in s.parts]
        assert all(max(c) < 0.05 for c in colors)
    finally:
        e.close()


@pytest.mark.slow
def test_parallel_env_vectorises():
    from torchrl.envs import ParallelEnv

    from ttp_rl.envs import ManiSkillTactileEnv

    penv = ParallelEnv(2, lambda: ManiSkillTactileEnv("TactilePlugIn-v1"), mp_start_method="spawn")
    try:
        penv.set_seed(5)
        td = penv.rollout(3, break_when_any_done=False)
        assert td.batch_size == (2, 3)
        assert td["next", keys.TACTILE_KEY].shape == (2, 3, keys.NUM_HANDS, keys.NUM_TAXELS)
    finally:
        penv.close()


def _leaves(td) -> dict:
    from tensordict import TensorDictBase

    return {
        k: td.get(k)
        for k in td.keys(True, True, is_leaf=lambda cls: not issubclass(cls, TensorDictBase))
    }


def _assert_same_leaves(got: dict, want: dict) -> None:
    """The same keys, and per key the same dtype, shape and values (or equal non-tensors)."""
    assert got.keys() == want.keys()
    for k, v in got.items():
        if isinstance(v, torch.Tensor):
            assert v.dtype == want[k].dtype and v.shape == want[k].shape, k
            assert torch.equal(v, want[k]), k
        else:
            assert v == want[k], k


def test_step_mdp_matches_torchrl_generic_one(fast_env):
    env = fast_env
    from tensordict import TensorDict

    fast = env._step_mdp
    assert fast is env._step_mdp  # cached, as TorchRL caches its own
    env.set_seed(2)
    td = env.reset()
    td.set("policy_extra", torch.ones(3))  # entries of the policy's are carried over
    td.set(("collector", "traj_ids"), torch.tensor(4))
    for _ in range(3):
        stepped = env.step(td.set(keys.ACTION_KEY, env.action_spec.rand()))
        out, ref = fast(stepped), fast.generic(stepped)
        got, want = _leaves(out), _leaves(ref)
        assert got.keys() == want.keys()
        for k, v in got.items():
            if isinstance(v, torch.Tensor):
                assert v is want[k], k  # the same tensors, as TorchRL's own
            else:
                assert v == want[k], k
        # new containers: writing into the next root does not touch the stored step
        assert out["observation"] is not stepped["next", "observation"]
        assert out["info"] is not stepped["next", "info"]
        assert out["collector"] is not stepped["collector"]
        assert isinstance(out, TensorDict) and out.batch_size == env.batch_size
        td = out


def test_step_mdp_falls_back_on_a_foreign_layout(fast_env):
    env = fast_env
    td = env.reset()
    td.set(("observation", "extra"), torch.zeros(2))  # not in the specs: must be kept
    stepped = env.step(td.set(keys.ACTION_KEY, env.action_spec.rand()))
    out = env._step_mdp(stepped)
    assert torch.equal(out["observation", "extra"], torch.zeros(2))
    assert torch.equal(out[keys.STATE_KEY], stepped["next", keys.STATE_KEY])


def test_fast_step_matches_torchrl_step(fast_env):
    env = fast_env
    """ManiSkillTactileEnv.step (its common case done directly) = TorchRL's EnvBase.step, on
    the same ``_step`` output."""
    from torchrl.envs import EnvBase

    env.set_seed(3)
    td = env.reset()
    action = _hold_action(env)
    action[0] = 5.0  # clipped and counted
    nxt = env._step(td.clone().set(keys.ACTION_KEY, action))
    env.__dict__["_step"] = lambda _: nxt.clone()  # the same output for both
    try:
        fast = env.step(td.clone().set(keys.ACTION_KEY, action))
        ref = EnvBase.step(env, td.clone().set(keys.ACTION_KEY, action))
    finally:
        del env.__dict__["_step"]
    _assert_same_leaves(_leaves(fast), _leaves(ref))
    assert fast.batch_size == ref.batch_size and fast.device == ref.device
    assert int(fast["next", keys.ACTION_CLIP_COUNT_KEY]) == 1


def test_fast_step_falls_back_to_torchrl(fast_env):
    env = fast_env
    td = env.reset()
    td.set("_step", torch.tensor(True))  # a partial step: TorchRL's own handling
    out = env.step(td.set(keys.ACTION_KEY, _hold_action(env)))
    assert bool(out["_step"])  # TorchRL's step keeps it (the env is batch-locked)
    assert out["next", keys.STATE_KEY].shape == (keys.ACTION_DIM,)
    env.run_type_checks = True
    try:
        out = env.step(env.reset().set(keys.ACTION_KEY, _hold_action(env)))
        assert out["next", "reward"].shape == (1,)
    finally:
        env.run_type_checks = False


def test_any_done_writes_the_reset_flag(fast_env):
    env = fast_env
    td = env.reset()
    assert env.any_done(td) is False and "_reset" not in td.keys()
    td.set("done", torch.tensor([True]))
    assert env.any_done(td) is True and bool(td["_reset"])
    assert td["_reset"] is not td["done"]


def test_info_entries_are_the_unbatched_task_metrics(env):
    from ttp_rl.envs.env_state import split_info

    td = env.reset()
    info = env.ms_env.get_info()
    out, finite = split_info(info)
    assert finite and "elapsed_steps" not in out
    for name, value in out.items():
        assert torch.equal(value, info[name][0]), name
        assert value.shape == td["info", name].shape and value.dtype == td["info", name].dtype
    info["plug_socket_force"] = torch.tensor([float("inf")])
    assert split_info(info)[1] is False


def test_image_every_renders_at_the_policys_queries():
    """``image_every=k``: frames at the steps 0, k, 2k, ... are the renders of rendering every
    step; the frames between repeat the last one."""
    from ttp_rl.envs import ManiSkillTactileEnv

    kwargs = dict(obs_mode="rgb", env_kwargs={"sensor_configs": {"width": 32, "height": 32}})
    frames = {}
    for k in (1, 3):
        env = ManiSkillTactileEnv("TactilePlugIn-v1", image_every=k, **kwargs)
        env.set_seed(5)
        td = env.reset()
        hold = _hold_action(env)
        seen = [td[keys.IMAGE_KEY].clone()]
        for _ in range(6):
            td = env.step(td.set(keys.ACTION_KEY, hold))["next"]
            seen.append(td[keys.IMAGE_KEY].clone())
        frames[k] = seen
        env.close()
    every, sparse = frames[1], frames[3]
    assert not all(torch.equal(every[0], f) for f in every[1:])  # the scene changes
    for t in range(7):
        assert torch.equal(sparse[t], every[t - t % 3]), t
