"""The held tool (ttp_rl.envs.held_tool): a press of known force on the tool is felt by the hand's
cell arrays, the counts rising with the force; the tool stays in the hand while the arm moves;
bad arguments raise (simulator)."""

import math

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    from ttp_rl.envs.vulkan import import_sapien

    import_sapien()
    import gymnasium as gym

    import ttp_rl.envs.tasks.vase_wiping  # noqa: F401  (a task holding a sponge)

    env = gym.make("VaseWiping-v1", num_envs=1, obs_mode="state", control_mode="pd_ee_pose",
                   sim_backend="physx_cpu", render_backend="cpu", reward_mode="none")
    yield env.unwrapped
    env.close()


def _action(pos, pitch=-0.19, yaw=0.0):
    """pd_ee_pose: the tcp at ``pos`` (world; the root is at x = -0.615), palm down."""
    a = np.zeros(12, np.float32)
    a[:3] = [pos[0] + 0.615, pos[1], pos[2]]
    a[3:6] = [math.pi, pitch, yaw]
    return torch.tensor(a)[None]


def _palm_counts(ms) -> float:
    return float(ms.tactile_sensors["inspire_right"].field_np[0].sum())


def test_a_press_on_the_tool_is_felt_by_the_arrays(env):
    ms = env
    ms.reset(seed=5)
    high = [-0.05, 0.0, 0.30]  # well above the vase: the sponge touches nothing but the palm
    for _ in range(25):
        ms.step(_action(high))
    held = ms.sponge
    base = _palm_counts(ms)
    counts, loads = [], []
    for force in (0.0, 2.0, 4.0, 8.0, 16.0):
        push = -force * held.world_axis  # into the palm

        def before(push=push):
            held.tool_body.add_force_at_point(push.tolist(), held.tool_body.entity_pose.p)

        ms._before_simulation_step = before
        for _ in range(6):
            ms.step(_action(high))
        counts.append(_palm_counts(ms))
        loads.append(held.grip_load(ms.step_contacts(), inv_dt=ms.sim_freq).total)
    del ms._before_simulation_step
    assert counts[0] == pytest.approx(base, abs=50)  # the grip's preload alone
    assert all(b > a for a, b in zip(counts, counts[1:])), counts  # rising with the force
    assert all(b > a for a, b in zip(loads, loads[1:])), loads
    # the tool <-> palm contact carries the press (plus the preload, less the tool's weight)
    assert loads[-1] - loads[0] == pytest.approx(16.0, rel=0.15), loads
    per_newton = (counts[3] - counts[1]) / 6.0
    assert 150 < per_newton < 400, counts  # the palm array's ~270 counts per newton


def test_the_tool_stays_in_the_hand_while_the_arm_moves(env):
    ms = env
    ms.reset(seed=6)
    held = ms.sponge
    worst_offset, worst_drift = 0.0, 0.0
    path = [[-0.05, 0.0, 0.30], [0.05, 0.12, 0.25], [-0.1, -0.12, 0.32], [0.0, 0.0, 0.22]]
    for goal, yaw in zip(path, (0.0, 0.6, -0.6, 0.0)):
        for _ in range(12):
            ms.step(_action(goal, yaw=yaw))
            worst_offset = max(worst_offset, abs(held.offset))
            seat = held.link_body.entity_pose * held.pose_in_link
            drift = np.linalg.norm(np.asarray(held.tool_body.entity_pose.p) - np.asarray(seat.p))
            worst_drift = max(worst_drift, float(drift))
    assert np.linalg.norm(ms.agent.tcp.pose.p[0].numpy() - path[-1]) < 0.02  # the arm moved
    assert worst_offset <= held.travel + 1e-3
    assert worst_drift < held.travel + 2e-3  # never left its seat by more than its stroke


def test_bad_arguments_raise(env):
    from ttp_rl.envs.held_tool import HeldTool, build_box_tool, frame_with_x

    ms = env
    link = ms.agent.robot.links_map["right_hand_hand_base_link"]
    with pytest.raises(ValueError, match="anchor must be another link"):
        HeldTool(ms.scene, ms.sponge.tool, link, link, pose_in_link=ms.sponge.pose_in_link)
    with pytest.raises(ValueError, match="stiffness > 0"):
        HeldTool(ms.scene, ms.sponge.tool, link, ms.sponge.anchor,
                 pose_in_link=ms.sponge.pose_in_link, stiffness=0.0)
    with pytest.raises(ValueError, match="exceeds the stroke"):
        HeldTool(ms.scene, ms.sponge.tool, link, ms.sponge.anchor,
                 pose_in_link=ms.sponge.pose_in_link, preload=5.0, stiffness=100.0, travel=0.01)
    with pytest.raises(ValueError, match="mass must be > 0"):
        build_box_tool(ms.scene, [((0, 0, 0), (0.01, 0.01, 0.01))], mass=0.0, name="bad")
    with pytest.raises(ValueError, match="half_size"):
        build_box_tool(ms.scene, [((0, 0, 0), (0.01, -0.01, 0.01))], mass=0.1, name="bad")
    with pytest.raises(ValueError, match="non-zero 3-vector"):
        frame_with_x((0.0, 0.0, 0.0))
    q = frame_with_x((0.0, 0.0, 1.0))  # x onto z: a quarter turn about -y
    from scipy.spatial.transform import Rotation

    rotated = Rotation.from_quat([q[1], q[2], q[3], q[0]]).apply([1.0, 0.0, 0.0])
    assert np.allclose(rotated, [0.0, 0.0, 1.0])
