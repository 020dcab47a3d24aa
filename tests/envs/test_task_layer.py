"""The task layer: every registered task's specs and a random rollout, a throwaway task declared
in a few lines (another robot, another sensor), the evaluation command and bad input."""

import json

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from ttp_rl import keys
from ttp_rl.envs.tasks import TASK_MODULES, TASKS

pytestmark = pytest.mark.sim

STICK_ID = "TtpStickPoke-v0"


@pytest.mark.parametrize("env_id", sorted(TASK_MODULES))
def test_every_registered_task_checks_and_rolls_out(env_id):
    from ttp_rl.envs.env import ManiSkillTactileEnv
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.envs.transforms import make_tactile_env

    spec = get_task(env_id)
    assert env_id in spec.splits.values()
    env = ManiSkillTactileEnv(env_id)
    try:
        check_env_specs(env)
        for sensor in spec.sensors:  # each sensor's native reading under its own key
            assert keys.tactile_native_key(sensor.uid) in env.observation_spec.keys(True, True)
    finally:
        env.close()
    env = make_tactile_env(env_id, history_length=2, history_stride=2)
    try:
        env.set_seed(0)
        rollout = env.rollout(6)  # random unified actions, mapped to the controller
        assert rollout.get(("next", keys.TACTILE_KEY)).shape[-2:] == (2, 351)
        assert rollout.get(("next", keys.STATE_KEY)).isfinite().all()
    finally:
        env.close()


@pytest.fixture
def stick_task():
    """A task from a few lines: ManiSkill's panda_stick (its own embodiment, registered here)
    with two gel pads on the stick's sides, poking a cube."""
    from ttp_rl.envs.pads import TactilePadConfig
    from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec
    from ttp_rl.envs.tasks import register_task
    from ttp_rl.envs.tasks.base import TactileTask
    from ttp_rl.envs.vulkan import import_sapien
    from ttp_rl.spaces.adapter import Embodiment, FieldMap
    from ttp_rl.spaces.embodiments import EMBODIMENTS, register_embodiment

    sapien = import_sapien()
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env
    from mani_skill.utils.scene_builder.table import TableSceneBuilder

    name = "test_panda_stick"
    register_embodiment(Embodiment(
        name=name, native_dim=7, hands=("right",), tactile_hands=("right",),
        tactile_sensor="gripper_gel_pad",
        fields=(FieldMap("joints", "arm_joint_position", tuple(f"j{i}" for i in range(7))),)))
    side = dict(origin=(0.0, 0.0, 0.13), size=(0.01, 0.02), grid=None)
    pads = (TactilePadConfig("panda_hand", normal=(1.0, 0.0, 0.0), u_axis=(0.0, 1.0, 0.0), **side),
            TactilePadConfig("panda_hand", normal=(-1.0, 0.0, 0.0), u_axis=(0.0, -1.0, 0.0),
                             **side))
    spec = TaskSpec(name="StickPoke", env_id=STICK_ID, embodiment=name,
                    robots=(RobotSpec("panda_stick"),), instruction="poke the cube",
                    sensors=(SensorSpec("stick_pads", kind="gripper_gel_pad", pads=pads,
                                        grid=(4, 3)),),
                    control_mode="pd_joint_pos")

    class StickPoke(TactileTask, BaseEnv):
        SUPPORTED_ROBOTS = ["panda_stick"]
        task_spec = spec

        def __init__(self, *args, robot_uids="panda_stick", **kwargs):
            super().__init__(*args, robot_uids=robot_uids, **kwargs)

        def _load_agent(self, options):
            super()._load_agent(options, sapien.Pose(p=[-0.615, 0, 0]))

        def _load_scene(self, options):
            TableSceneBuilder(self).build()
            builder = self.scene.create_actor_builder()
            builder.add_box_collision(half_size=[0.02] * 3)
            builder.initial_pose = sapien.Pose(p=[0.0, 0.0, 0.02])
            self.cube = builder.build(name="cube")
            self.load_tactile()

        def _initialize_episode(self, env_idx, options):
            self.agent.reset(self.agent.keyframes["rest"].qpos)
            self.agent.robot.set_pose(sapien.Pose(p=[-0.615, 0, 0]))
            self.reset_tactile(options)

        def evaluate(self):
            return {"success": self.cube.pose.p[:, 0] > 0.05}

    if STICK_ID not in REGISTERED_ENVS:
        register_env(STICK_ID, max_episode_steps=20)(StickPoke)
    register_task(spec, __name__)
    try:
        yield spec
    finally:
        EMBODIMENTS.pop(name)
        TASKS.pop(spec.name)
        TASK_MODULES.pop(STICK_ID)


def test_a_task_is_its_declaration(stick_task):
    from ttp_rl.envs.robot_io import JointPositionIO
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(STICK_ID, history_length=0)
    try:
        base = env.base_env
        assert base.embodiment.name == "test_panda_stick"
        assert isinstance(base.robot_io, JointPositionIO)  # no robot code was written
        assert base.instruction == "poke the cube" and base.control_mode == "pd_joint_pos"
        check_env_specs(env)
        td = env.reset()
        assert td[keys.tactile_native_key("stick_pads")].shape == (2, 4, 3)
        assert td[keys.TACTILE_AVAILABLE_KEY].tolist() == [False, True]  # (left, right)
        state = td[keys.STATE_KEY]
        out = env.step(td.set(keys.ACTION_KEY, state.clone()))  # hold: the unified joints
        assert out["next", keys.STATE_KEY].isfinite().all()
        assert not bool(out["next", keys.ACTION_CLIPPED_KEY])
    finally:
        env.close()


def test_a_sensor_on_a_missing_link_lists_the_robots_links(stick_task):
    import dataclasses

    from mani_skill.utils.registration import REGISTERED_ENVS

    from ttp_rl.envs.env import ManiSkillTactileEnv

    cls = REGISTERED_ENVS[STICK_ID].cls
    (sensor,) = stick_task.sensors
    bad = dataclasses.replace(sensor, pads=(dataclasses.replace(sensor.pads[0],
                                                                link_name="panda_nose"),))
    original = cls.task_spec
    cls.task_spec = dataclasses.replace(stick_task, sensors=(bad,))
    try:
        with pytest.raises(KeyError, match=r"no link\(s\) \['panda_nose'\].*panda_hand"):
            ManiSkillTactileEnv(STICK_ID)
    finally:
        cls.task_spec = original


def test_an_unknown_task_lists_the_registered_ones(capsys):
    from ttp_rl.envs.evaluate import main
    from ttp_rl.envs.tasks import get_task

    with pytest.raises(KeyError, match="registered tasks: PlugIn, PlugInAxial, SoftHard"):
        get_task("Juggling")
    with pytest.raises(SystemExit):
        main(["Juggling", "--episodes", "1"])
    assert "registered tasks: PlugIn, PlugInAxial, SoftHard" in capsys.readouterr().err


def test_evaluate_prints_one_json_line_last(capsys):
    from ttp_rl.envs.evaluate import main

    report = main(["SoftHard-v1", "--policy", "random", "--episodes", "1", "--split", "id"])
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["task"] == "SoftHard" and last["policy"] == "random"
    assert last["episodes"] == 1 and last["seed"] == 0
    split = last["splits"]["id"]
    assert split["env_id"] == "SoftHard-v1" and "per_episode" not in split
    assert 0.0 <= split["success_rate"]["low"] <= split["success_rate"]["high"] <= 1.0
    assert set(split["metrics"]) <= {"object_to_bin_dist", "peak_press_force", "stiffness"}
    assert len(report["splits"]["id"]["per_episode"]) == 1
    row = report["splits"]["id"]["per_episode"][0]
    assert split["faults"] == {"physics_unstable": int(row["physics_unstable"]),
                               "action_clipped": int(row["action_clip_count"] > 0)}


def test_touch_zeroed_hides_every_reading():
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from ttp_rl.envs.evaluate import TouchZeroed

    seen = {}

    def look(t, n, f, s):
        seen.update(tactile=t, native=n, force=f, state=s)
        return torch.zeros(200)

    policy = TensorDictModule(look, in_keys=[keys.TACTILE_KEY, keys.tactile_native_key("p"),
                                             ("info", "pad_force"), keys.STATE_KEY],
                              out_keys=[keys.ACTION_KEY])
    td = TensorDict({keys.TACTILE_KEY: torch.ones(2, 351),
                     keys.tactile_native_key("p"): torch.ones(5),
                     ("info", "pad_force"): torch.ones(2, 3), keys.STATE_KEY: torch.ones(200)})
    TouchZeroed(policy, touch_info=("pad_force",))(td)
    assert not seen["tactile"].any() and not seen["native"].any() and not seen["force"].any()
    assert seen["state"].all()  # proprioception kept
    assert td[keys.TACTILE_KEY].all()  # the caller's tensordict is not changed
    assert keys.ACTION_KEY in td.keys(True)


def test_a_task_scores_by_success_or_by_one_of_its_metrics():
    """The suite's headline measure: Peeling's cm peeled; a score the task does not record is
    refused at declaration, naming the metrics it has."""
    from ttp_rl.envs.task_spec import RobotSpec, TaskSpec
    from ttp_rl.envs.tasks import get_task

    assert get_task("Peeling").score == "peeled_cm" and get_task("PlugIn").score == "success"
    with pytest.raises(ValueError, match=r"score 'cm' is neither 'success' nor one of its metrics"
                                         r" \['peeled_cm'\]"):
        TaskSpec(name="X", env_id="X-v1", embodiment="franka_inspire",
                 robots=(RobotSpec("panda_inspire_right"),), instruction="x",
                 metrics=("peeled_cm",), score="cm")
