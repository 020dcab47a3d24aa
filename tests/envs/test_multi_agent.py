"""Two arms on the task layer: a throwaway two-panda task declared in a few lines, its dict
action (one controller action per agent), both hands' touch, and a dict action missing an agent."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from ttp_rl import keys
from ttp_rl.envs.tasks import TASK_MODULES, TASKS

pytestmark = pytest.mark.sim

TWO_ID = "TtpTwoPandaSqueeze-v0"
AGENTS = ("panda-0", "panda-1")  # ManiSkill's agents_dict keys


@pytest.fixture(scope="module")
def two_arm_task():
    """Two pandas facing each other (right arm panda-0, left arm panda-1), gel pads on each
    gripper (hands right / left), a fixed cube between the left gripper's fingers."""
    from ttp_rl.envs.pads import panda_gel_pads
    from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec
    from ttp_rl.envs.tasks import register_task
    from ttp_rl.envs.tasks.base import TactileTask
    from ttp_rl.envs.vulkan import import_sapien
    from ttp_rl.spaces.adapter import Embodiment, FieldMap
    from ttp_rl.spaces.embodiments import EMBODIMENTS, register_embodiment

    sapien = import_sapien()
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env

    name = "test_dual_franka_gripper"
    fields = []
    for side, pre in (("right", ""), ("left", "left_")):
        fields += [
            FieldMap(f"{side}_arm_joints", f"{pre}arm_joint_position",
                     tuple(f"{side}_j{i}" for i in range(7))),
            FieldMap(f"{side}_eef_position", f"{pre}eef_position",
                     tuple(f"{side}_p{a}" for a in "xyz")),
            FieldMap(f"{side}_eef_rotation", f"{pre}eef_rotation",
                     tuple(f"{side}_r{a}" for a in "xyz")),
            FieldMap("gripper" if side == "right" else "left_gripper",
                     f"{pre}gripper_position", (f"{side}_grip",)),
        ]
    register_embodiment(Embodiment(name=name, native_dim=28, fields=tuple(fields),
                                   hands=("left", "right"), tactile_hands=("left", "right"),
                                   tactile_sensor="gripper_gel_pad"))
    io = "ttp_rl.envs.robot_io:PandaGripperIO"  # the panda's, on this embodiment's fields
    robots = (RobotSpec("panda", io=io, side="right"), RobotSpec("panda", io=io, side="left"))
    sensors = (SensorSpec("right_pads", kind="gripper_gel_pad", pads=panda_gel_pads(),
                          hand="right", agent="panda-0", grid=(4, 3)),
               SensorSpec("left_pads", kind="gripper_gel_pad", pads=panda_gel_pads(),
                          hand="left", agent="panda-1", grid=(4, 3)))
    spec = TaskSpec(name="TwoPandaSqueeze", env_id=TWO_ID, embodiment=name, robots=robots,
                    instruction="squeeze the cube with the left gripper", sensors=sensors)
    poses = [sapien.Pose(p=[-0.6, 0.0, 0.0]), sapien.Pose(p=[0.6, 0.0, 0.0], q=[0, 0, 0, 1])]

    class TwoPandaSqueeze(TactileTask, BaseEnv):
        SUPPORTED_ROBOTS = [("panda", "panda")]
        task_spec = spec

        def __init__(self, *args, robot_uids=("panda", "panda"), **kwargs):
            super().__init__(*args, robot_uids=robot_uids, **kwargs)

        def _load_agent(self, options):
            super()._load_agent(options, poses)

        def _load_scene(self, options):
            builder = self.scene.create_actor_builder()
            builder.add_box_collision(half_size=[0.015, 0.015, 0.015])
            builder.initial_pose = sapien.Pose(p=[0.0, 0.0, 1.0])
            self.cube = builder.build_kinematic(name="cube")
            self.load_tactile()

        def _initialize_episode(self, env_idx, options):
            for agent, pose in zip(self.agent.agents, poses, strict=True):
                agent.reset(agent.keyframes["rest"].qpos)
                agent.robot.set_pose(pose)
            self.cube.set_pose(self.agent.agents[1].tcp.pose)  # between the left fingers
            self.reset_tactile(options)

        def evaluate(self):
            return {"success": torch.zeros(1, dtype=torch.bool)}

    if TWO_ID not in REGISTERED_ENVS:
        register_env(TWO_ID, max_episode_steps=30)(TwoPandaSqueeze)
    register_task(spec, __name__)
    try:
        yield spec
    finally:
        EMBODIMENTS.pop(name)
        TASKS.pop(spec.name)
        TASK_MODULES.pop(TWO_ID)


def test_two_arms_dict_action_and_both_hands_touch(two_arm_task):
    from ttp_rl.envs.multi_agent_io import MultiAgentIO
    from ttp_rl.envs.robot_io import PandaGripperIO
    from ttp_rl.envs.transforms import make_tactile_env

    env = make_tactile_env(TWO_ID, history_length=0)
    try:
        base = env.base_env
        assert isinstance(base.robot_io, MultiAgentIO)
        assert base.robot_io.sides == {"panda-0": "right", "panda-1": "left"}
        spec = base.full_action_spec[keys.ACTION_KEY]
        assert set(spec.keys()) == set(AGENTS)  # one controller action per agent
        assert spec["panda-0"].shape == (7,)
        check_env_specs(base)
        check_env_specs(env)
        td = env.reset()
        assert td[keys.TACTILE_AVAILABLE_KEY].tolist() == [True, True]
        state = td[keys.STATE_KEY]  # [200]: both arms
        native, raw = base.embodiment.from_unified(state), base.native_state()
        joints = [*range(7), 13, *range(14, 21), 27]  # both arms' joints and grippers
        assert torch.allclose(native[joints], raw[joints], atol=1e-6)  # (eef: reference-relative)
        # the unified action reaches each agent's controller: left gripper closes, right holds
        action = state.clone()
        action[keys_slot("left_gripper_position")] = 0.0
        sent = env.transform[1].inv(TensorDict({keys.ACTION_KEY: action}))[keys.ACTION_KEY]
        assert set(sent.keys()) == set(AGENTS)
        closed = float(PandaGripperIO.gripper_command(torch.zeros(1)))  # finger target 0
        assert float(sent["panda-1"][-1]) == pytest.approx(closed)
        assert float(sent["panda-0"][-1]) > 0.9  # open, as it is
        for _ in range(12):
            out = env.step(td.set(keys.ACTION_KEY, action))
            td = out["next"]
        assert not bool(td[keys.ENV_INFO_KEY, "action_clipped"])
        touch = td[keys.TACTILE_KEY]  # [2, 351] (left, right)
        left_native = td[keys.tactile_native_key("left_pads")]
        assert left_native.shape == (2, 4, 3) and float(left_native.max()) > 0
        assert float(touch[0].max()) > 0 and float(touch[1].max()) == 0.0
        assert float(td[keys.tactile_native_key("right_pads")].abs().max()) == 0.0
    finally:
        env.close()


def keys_slot(name):
    from ttp_rl.spaces.action import slot

    return slot(name)


def test_a_dict_action_missing_an_agent_names_it(two_arm_task):
    from ttp_rl.envs.env import ManiSkillTactileEnv

    env = ManiSkillTactileEnv(TWO_ID)
    try:
        td = env.reset()
        full = env.full_action_spec[keys.ACTION_KEY].zero()  # TensorDict: agent key -> [7]
        td.set(keys.ACTION_KEY, full.exclude("panda-1"))
        with pytest.raises(KeyError, match=r"no entry for agent\(s\) \['panda-1'\]"):
            env.step(td)
        with pytest.raises(TypeError, match="one entry per agent"):
            env.step(td.set(keys.ACTION_KEY, torch.zeros(14)))
        state = env.native_state()
        with pytest.raises(KeyError, match=r"no entry for agent\(s\) \['panda-0'\]"):
            env.robot_io.from_controller({"panda-1": torch.zeros(7)}, state,
                                         control_mode="pd_ee_pose")
        # the round trip: controller actions -> native -> the same controller actions
        sent = {k: v for k, v in env.robot_io.to_controller(state, control_mode="pd_ee_pose")
                .items()}
        back = env.robot_io.from_controller(sent, state, control_mode="pd_ee_pose")
        assert torch.allclose(back, state, atol=1e-5)
    finally:
        env.close()


def test_two_arm_declarations_are_checked(two_arm_task):
    import dataclasses

    from ttp_rl.envs.multi_agent_io import MultiAgentIO
    from ttp_rl.envs.robot_io import make_robot_io

    with pytest.raises(ValueError, match="sides"):
        dataclasses.replace(two_arm_task, robots=(two_arm_task.robots[0],) * 2)
    bad = dataclasses.replace(two_arm_task.sensors[0], agent="panda")
    with pytest.raises(ValueError, match=r"names agent 'panda'.*panda-0"):
        dataclasses.replace(two_arm_task, sensors=(bad, two_arm_task.sensors[1]))
    right = make_robot_io(two_arm_task.embodiment, io="ttp_rl.envs.robot_io:PandaGripperIO",
                          agent_key="panda-0")
    with pytest.raises(ValueError, match=r"read by both agent 'panda-0' and 'panda-x'"):
        MultiAgentIO({"panda-0": right, "panda-x": make_robot_io(
            two_arm_task.embodiment, io="ttp_rl.envs.robot_io:PandaGripperIO",
            agent_key="panda-x")})
