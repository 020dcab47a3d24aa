"""The panda + Inspire hand agent ``panda_inspire_right`` and the Inspire arrays' geometry.

Simulator tests (``sim``) build a minimal ManiSkill task around the agent (a table, the agent
at its ``rest`` keyframe) on the CPU backends, and measure the arrays against the links' PhysX
collision hulls.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from ttp_rl.envs.robots.inspire_arrays import INSPIRE_ARRAY_NAMES, inspire_cell_arrays
from ttp_rl.spaces.tactile_robot import INSPIRE_GRIDS, INSPIRE_NUM_CELLS

ENV_ID = "TtpPandaInspireProbe-v0"
ROOT = (-0.615, 0.0, 0.0)  # robot base on the table, as ManiSkill's panda tasks
# the link whose origin (or the fingertip frame) lies distal of each array-carrying link
_NEXT = {"proximal": "middle", "middle": "tip", "thumb_metacarpal": "thumb_proximal",
         "thumb_proximal": "thumb_distal", "thumb_distal": "thumb_tip",
         "hand_base_link": "middle_proximal"}  # fmt: skip


def _register_probe_env() -> None:
    from ttp_rl.envs.robots import panda_inspire  # noqa: F401  (registers the agent)
    from ttp_rl.envs.vulkan import import_sapien

    sapien = import_sapien()
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env
    from mani_skill.utils.scene_builder.table import TableSceneBuilder

    if ENV_ID in REGISTERED_ENVS:
        return

    class ProbeEnv(BaseEnv):
        SUPPORTED_ROBOTS = ["panda_inspire_right"]

        def __init__(self, *args, robot_uids="panda_inspire_right", **kwargs):
            super().__init__(*args, robot_uids=robot_uids, **kwargs)

        @property
        def _default_sensor_configs(self):
            return []

        @property
        def _default_human_render_camera_configs(self):
            return []

        def _load_agent(self, options):
            super()._load_agent(options, sapien.Pose(p=ROOT))

        def _load_scene(self, options):
            self.table_scene = TableSceneBuilder(self)
            self.table_scene.build()

        def _initialize_episode(self, env_idx, options):
            self.table_scene.initialize(env_idx)
            qpos = torch.as_tensor(self.agent.keyframes["rest"].qpos)[None]  # [1, 19]
            self.agent.robot.set_qpos(qpos)
            self.agent.robot.set_pose(sapien.Pose(p=ROOT))

        def evaluate(self):
            return {}

        def _get_obs_extra(self, info):
            return {}

        def compute_dense_reward(self, obs, action, info):
            return torch.zeros(self.num_envs)

        def compute_normalized_dense_reward(self, obs, action, info):
            return torch.zeros(self.num_envs)

    register_env(ENV_ID, max_episode_steps=500)(ProbeEnv)


def _make(control_mode: str):
    import gymnasium as gym

    _register_probe_env()
    return gym.make(ENV_ID, num_envs=1, sim_backend="physx_cpu", render_backend="cpu",
                    obs_mode="state", control_mode=control_mode)  # fmt: skip


@pytest.fixture(scope="module")
def ee_env():
    e = _make("pd_ee_pose")
    yield e
    e.close()


def _tcp_action(agent) -> torch.Tensor:
    """``[1, 6]``: the tcp's current root-frame pose as a ``pd_ee_pose`` arm action."""
    from mani_skill.utils.geometry.rotation_conversions import (
        matrix_to_euler_angles,
        quaternion_to_matrix,
    )

    rel = agent.robot.pose.inv() * agent.tcp.pose
    return torch.cat([rel.p, matrix_to_euler_angles(quaternion_to_matrix(rel.q), "XYZ")], -1)


def _qpos_of(agent, names) -> np.ndarray:
    order = [j.name for j in agent.robot.active_joints]
    return agent.robot.get_qpos()[0, [order.index(n) for n in names]].numpy()


# -- the agent ------------------------------------------------------------------------------------
@pytest.mark.sim
def test_urdf_is_cached_by_content(tmp_path, monkeypatch):
    from ttp_rl.envs.robots import panda_inspire as pi

    a = pi.write_panda_inspire_urdf(tmp_path)
    assert a == pi.write_panda_inspire_urdf(tmp_path) and a.name.startswith("panda_inspire_right-")
    text = a.read_text()
    assert 'name="panda_inspire_mount_joint"' in text and f'name="{pi.TCP_LINK}"' in text
    assert "../" not in text  # mesh paths are absolute
    monkeypatch.setattr(pi, "build_panda_inspire_urdf", lambda: text.replace("0.06", "0.07"))
    b = pi.write_panda_inspire_urdf(tmp_path)
    assert b != a and b.is_file() and not list(tmp_path.glob(".*.tmp"))


@pytest.mark.sim
def test_action_layout_and_rest_pose(ee_env):
    from ttp_rl.envs.robots.panda_inspire import (
        ARM_JOINTS,
        HAND_DRIVEN_JOINTS,
        HAND_JOINT_LIMITS,
        HAND_MIMIC_JOINTS,
    )

    ee_env.reset(seed=0)
    agent = ee_env.unwrapped.agent
    space = ee_env.unwrapped.single_action_space
    assert space.shape == (12,)
    ctrl = agent.controller.controllers
    assert list(ctrl) == ["arm", "hand", "passive"]
    assert [j.name for j in ctrl["arm"].joints] == list(ARM_JOINTS)
    assert [j.name for j in ctrl["hand"].joints] == list(HAND_DRIVEN_JOINTS)
    assert [j.name for j in ctrl["passive"].joints] == list(HAND_MIMIC_JOINTS)
    low, high = space.low[6:], space.high[6:]
    np.testing.assert_allclose(low, [HAND_JOINT_LIMITS[j][0] for j in HAND_DRIVEN_JOINTS], 1e-6)
    np.testing.assert_allclose(high, 0.0)
    # rest: palm down (hand base +z -> world -z), fingers away from the base (+x), tcp z down
    from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix

    hb = quaternion_to_matrix(agent.robot.links_map["right_hand_hand_base_link"].pose.q)[0]
    tcp = quaternion_to_matrix(agent.tcp.pose.q)[0]
    assert hb[2, 2] < -0.999 and hb[0, 1] > 0.999
    assert tcp[2, 2] < -0.999 and tcp[0, 0] > 0.999
    assert 0.15 < float(agent.tcp.pose.p[0, 2]) < 0.25  # tcp ~20 cm above the table


@pytest.mark.sim
def test_fingers_close_and_open_while_the_tcp_holds(ee_env):
    from ttp_rl.envs.robots.panda_inspire import HAND_DRIVEN_JOINTS, HAND_JOINT_LIMITS

    ee_env.reset(seed=0)
    agent = ee_env.unwrapped.agent
    hold = _tcp_action(agent)  # [1, 6]
    p0 = agent.tcp.pose.p.clone()
    closed = 0.95 * torch.tensor([HAND_JOINT_LIMITS[j][0] for j in HAND_DRIVEN_JOINTS])  # [6]
    fingers = [f"right_hand_{f}_{j}_joint" for f in ("index", "middle", "ring", "pinky")
               for j in ("MCP", "PIP")]  # fmt: skip
    for k in range(100):  # ramp closed over 30 steps, hold, ramp open over 30 steps, hold
        frac = min(k / 30, 1.0) if k < 50 else max(0.0, 1 - (k - 50) / 30)
        ee_env.step(torch.cat([hold, frac * closed[None]], -1))
        q = agent.robot.get_qpos()
        assert torch.isfinite(q).all(), f"NaN / inf qpos at step {k}"
        if k == 49:  # closed
            np.testing.assert_allclose(_qpos_of(agent, HAND_DRIVEN_JOINTS), closed, atol=0.03)
            mcp, pip = _qpos_of(agent, fingers).reshape(4, 2).T  # the mimic PIPs follow
            np.testing.assert_allclose(pip, 1.06399 * mcp - 0.167348, atol=0.05)
    np.testing.assert_allclose(_qpos_of(agent, HAND_DRIVEN_JOINTS), 0.0, atol=0.03)
    assert float((agent.tcp.pose.p - p0).norm()) < 5e-3


@pytest.mark.sim
def test_hand_target_moves_at_most_max_delta_a_step(ee_env):
    """A full close commanded at once is reached in steps of ``hand_max_delta``, not dropped."""
    from ttp_rl.envs.robots.panda_inspire import (
        HAND_DRIVEN_JOINTS,
        HAND_JOINT_LIMITS,
        PandaInspireRight,
    )

    ee_env.reset(seed=0)
    agent = ee_env.unwrapped.agent
    hand = agent.controller.controllers["hand"]
    step = PandaInspireRight.hand_max_delta
    assert hand.config.max_delta == step == 0.05
    hold = _tcp_action(agent)  # [1, 6]
    closed = torch.tensor([HAND_JOINT_LIMITS[j][0] for j in HAND_DRIVEN_JOINTS])  # [6]
    prev = hand._target_qpos.clone()  # [1, 6], the rest qpos after reset
    np.testing.assert_allclose(prev[0].numpy(), 0.0, atol=1e-4)
    n = int(np.ceil(float(-closed.min()) / step))  # 27 steps for the 1.34 rad MCPs
    for k in range(n + 3):
        ee_env.step(torch.cat([hold, closed[None]], -1))
        target = hand._target_qpos.clone()
        moved = (target - prev).abs()
        assert float(moved.max()) <= step + 1e-6, f"step {k}: the target jumped {moved}"
        if k == 0:  # every joint still short of its goal moved by exactly one step
            np.testing.assert_allclose(moved[0].numpy(), step, atol=1e-6)
        prev = target
    np.testing.assert_allclose(prev[0].numpy(), closed.numpy(), atol=1e-6)  # the goal reached
    assert torch.isfinite(agent.robot.get_qpos()).all()


@pytest.mark.sim
def test_rate_limited_config_refuses_bad_steps():
    from ttp_rl.envs.robots.rate_limited import RateLimitedJointPosControllerConfig

    with pytest.raises(ValueError, match="max_delta=0"):
        RateLimitedJointPosControllerConfig(["j"], None, None, 1.0, 1.0, max_delta=0.0)
    with pytest.raises(ValueError, match="use_delta"):
        RateLimitedJointPosControllerConfig(["j"], None, None, 1.0, 1.0, use_delta=True)


@pytest.mark.sim
def test_ee_pose_moves_the_tcp(ee_env):
    ee_env.reset(seed=0)
    agent = ee_env.unwrapped.agent
    target = _tcp_action(agent)
    target[0, 2] -= 0.05
    goal = agent.tcp.pose.p.clone() - torch.tensor([0.0, 0.0, 0.05])
    for _ in range(40):
        ee_env.step(torch.cat([target, torch.zeros(1, 6)], -1))
    assert torch.isfinite(agent.robot.get_qpos()).all()
    assert float((agent.tcp.pose.p - goal).norm()) < 0.01


@pytest.mark.sim
def test_joint_pos_mode_holds_the_rest_keyframe():
    from ttp_rl.envs.robots.panda_inspire import ARM_JOINTS, ARM_REST_QPOS

    env = _make("pd_joint_pos")
    try:
        env.reset(seed=0)
        agent = env.unwrapped.agent
        assert env.unwrapped.single_action_space.shape == (13,)
        action = torch.tensor([[*ARM_REST_QPOS, *([0.0] * 6)]])  # [1, 13]
        for _ in range(20):
            env.step(action)
        assert torch.isfinite(agent.robot.get_qpos()).all()
        np.testing.assert_allclose(_qpos_of(agent, ARM_JOINTS), ARM_REST_QPOS, atol=0.02)
    finally:
        env.close()


# -- the arrays ------------------------------------------------------------------------------------
def test_arrays_follow_inspire_grids():
    for side in ("right", "left"):
        pads = inspire_cell_arrays(side)
        assert tuple(p.name for p in pads) == tuple(INSPIRE_GRIDS) == INSPIRE_ARRAY_NAMES
        assert [p.grid for p in pads] == [(r, c) for r, c, _ in INSPIRE_GRIDS.values()]
        assert sum(p.grid[0] * p.grid[1] for p in pads) == INSPIRE_NUM_CELLS
        for p in pads:
            assert p.link_name.startswith(f"{side}_hand_") and p.shape_index is None
            n, u = np.array(p.normal), np.array(p.u_axis)
            assert abs(np.linalg.norm(n) - 1) < 1e-9 and abs(n @ u) < 1e-9
            assert 0.003 <= min(p.size) and max(p.size) <= 0.05 and p.thickness_tol >= 2e-3
    with pytest.raises(ValueError):
        inspire_cell_arrays("middle")


def test_light_imports():
    code = ("import sys, ttp_rl.envs.robots, ttp_rl.envs.robots.inspire_arrays; "
            "assert 'sapien' not in sys.modules and 'mani_skill' not in sys.modules")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})


def _hand_geometry(articulation, names=None):
    """(link name -> hull vertices ``[V, 3]`` in the link frame (links with one collision
    shape), link name -> link pose ``[4, 4]`` at qpos 0 in the root frame) of a SAPIEN
    ``PhysxArticulation``; ``names``: the links' names (ManiSkill prefixes the SAPIEN ones)."""
    links = articulation.get_links()
    names = [lk.name for lk in links] if names is None else names
    assert all(lk.name.endswith(n) for lk, n in zip(links, names, strict=True))
    model = articulation.create_pinocchio_model()
    model.compute_forward_kinematics(np.zeros(articulation.dof))
    poses = {n: model.get_link_pose(i).to_transformation_matrix() for i, n in enumerate(names)}
    out = {}
    for lk, name in zip(links, names):
        shapes = lk.get_collision_shapes()
        if len(shapes) == 1:
            s = shapes[0]
            m = s.local_pose.to_transformation_matrix()
            v = s.get_vertices() * s.get_scale()
            out[name] = v @ m[:3, :3].T + m[:3, 3]
    return out, poses


def _distal(name: str, poses) -> np.ndarray:
    """Unit vector, in link ``name``'s frame, toward its distal neighbour's origin."""
    pre, rest = name.split("_hand_", 1)
    key = rest if rest in _NEXT else rest.split("_", 1)[1]
    nxt = _NEXT[key] if rest in _NEXT else f"{rest.split('_', 1)[0]}_{_NEXT[key]}"
    d = (np.linalg.inv(poses[name]) @ poses[f"{pre}_hand_{nxt}"])[:3, 3]
    return d / np.linalg.norm(d)


@pytest.mark.sim
@pytest.mark.parametrize("side", ["right", "left"])
def test_arrays_lie_on_the_link_hulls(side, ee_env):
    import trimesh
    from scipy.spatial import ConvexHull

    from ttp_rl.envs.gel_pad import pad_grid

    names = None
    if side == "right":  # the agent's own links
        robot = ee_env.unwrapped.agent.robot
        art, names = robot._objs[0], [lk.name for lk in robot.get_links()]
    else:  # ManiSkill's bundled left hand
        from mani_skill import PACKAGE_ASSET_DIR

        from ttp_rl.envs.vulkan import import_sapien

        loader = import_sapien().Scene().create_urdf_loader()
        loader.fix_root_link = True
        art = loader.load(f"{PACKAGE_ASSET_DIR}/robots/inspire_hand/RH56DFX-2LR/urdf/"
                          "inspire_hand_left.urdf")  # fmt: skip
    hulls, poses = _hand_geometry(art, names)
    for p in inspire_cell_arrays(side):
        assert p.link_name in hulls, f"{p.name}: no link {p.link_name!r} with one hull"
        verts = hulls[p.link_name]
        eq = ConvexHull(verts).equations  # [F, 4] outward unit normals, offsets
        mesh = trimesh.convex.convex_hull(verts)
        o, n, u = np.array(p.origin), np.array(p.normal), np.array(p.u_axis)
        v = np.cross(n, u)
        _, dist, _ = trimesh.proximity.closest_point(mesh, o[None])
        assert dist[0] <= p.thickness_tol, f"{p.name}: origin {dist[0] * 1e3:.2f} mm off the hull"
        # outward: a step along the normal leaves the hull, a step against it enters it
        assert (eq[:, :3] @ (o + 1e-3 * n) + eq[:, 3]).max() > 0, p.name
        assert (eq[:, :3] @ (o - 1e-3 * n) + eq[:, 3]).max() < 0, p.name
        # every cell lies on the face: a ray along -n enters the hull within thickness_tol
        uv = pad_grid(p.size, p.grid).numpy()  # [H*W, 2]
        start = o + uv[:, :1] * u + uv[:, 1:] * v + 0.05 * n  # [H*W, 3]
        nd, nq = eq[:, :3] @ -n, start @ eq[:, :3].T + eq[:, 3]  # [F], [H*W, F]
        t_in = np.where(nd < 0, -nq / np.where(nd < 0, nd, -1), -np.inf).max(1)  # [H*W]
        t_out = np.where(nd > 0, -nq / np.where(nd > 0, nd, 1), np.inf).min(1)
        assert (t_in <= t_out).all(), f"{p.name}: cells off the link"
        depth = np.abs(t_in - 0.05)
        assert depth.max() <= p.thickness_tol, f"{p.name}: cells {depth.max() * 1e3:.2f} mm deep"
        # rows run distally: v toward the distal neighbour (tips: their normal faces it)
        d = _distal(p.link_name, poses)
        if p.name.endswith("tip"):
            assert n @ d > 0.7 and v @ d > 0.0, p.name
        else:
            assert v @ d > 0.7, f"{p.name}: v . distal = {v @ d:.2f}"
