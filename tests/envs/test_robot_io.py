"""RobotIO on a robot whose controller orders its joints unlike qpos (ManiSkill's allegro hand):
JointPositionIO maps by joint name, not by position."""

import pytest
import torch

pytestmark = pytest.mark.sim


def test_joint_position_io_follows_the_controllers_joint_order():
    import gymnasium as gym

    from ttp_rl.envs.robot_io import make_robot_io
    from ttp_rl.envs.vulkan import import_sapien
    from ttp_rl.spaces.adapter import Embodiment, FieldMap
    from ttp_rl.spaces.embodiments import EMBODIMENTS, register_embodiment

    import_sapien()
    import mani_skill.envs  # noqa: F401  (registers the tasks)

    name = "test_allegro_16_joints"  # 16 joints in any 16 unified dims: only the order matters
    register_embodiment(Embodiment(
        name=name, native_dim=16, hands=("right",), tactile_hands=(), tactile_sensor="none",
        fields=(FieldMap("a", "arm_joint_position", tuple(f"a{i}" for i in range(7))),
                FieldMap("b", "left_arm_joint_position", tuple(f"b{i}" for i in range(7))),
                FieldMap("c", "gripper_position", ("c0",)),
                FieldMap("d", "left_gripper_position", ("d0",)))))
    env = gym.make("RotateSingleObjectInHandLevel0-v1",  # its robot: allegro_hand_right_touch
                   control_mode="pd_joint_pos", num_envs=1, sim_backend="physx_cpu",
                   render_backend="cpu")
    try:
        env.reset(seed=0)
        agent = env.unwrapped.agent
        qpos_names = [j.name for j in agent.robot.active_joints]
        subs = getattr(agent.controller, "controllers", {"": agent.controller})
        ctrl_names = [j.name for c in subs.values() for j in c.joints]
        assert qpos_names != ctrl_names  # the case this test is about
        io = make_robot_io(name, control_mode="pd_joint_pos")
        with pytest.raises(RuntimeError, match="bind"):
            io.to_controller(torch.zeros(16), control_mode="pd_joint_pos")
        io.bind(env.unwrapped)
        native = torch.arange(16.0)  # native dim k = qpos joint k
        action = io.to_controller(native, control_mode="pd_joint_pos")
        assert [qpos_names[int(k)] for k in action] == ctrl_names
        back = io.from_controller(action, torch.zeros(16), control_mode="pd_joint_pos")
        assert torch.equal(back, native)
        assert io.native_list() == pytest.approx(agent.robot.qpos[0].tolist())
    finally:
        env.close()
        EMBODIMENTS.pop(name)
