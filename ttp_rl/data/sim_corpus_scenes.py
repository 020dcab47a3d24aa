"""The scripted robot scenes of the simulated pre-training corpus (:mod:`ttp_rl.data.sim_corpus`).

None of them is one of ttp_rl's evaluated tasks (:mod:`ttp_rl.envs.tasks`): three are
ManiSkill's own built-ins with the panda gripper, one is a small table scene with the
``panda_inspire_right`` agent (:mod:`ttp_rl.envs.robots.panda_inspire`) registered here.

==================  ======================  =================  ================================
scene               ManiSkill env           embodiment         script (reads the true pose)
==================  ======================  =================  ================================
``pick_cube``       ``PickCube-v1``         franka_gripper     above the cube, down, close, lift
``stack_cube``      ``StackCube-v1``        franka_gripper     pick the red cube, put it on the
                                                               green one, open
``push_cube``       ``PushCube-v1``         franka_gripper     closed gripper behind the cube,
                                                               push it 12 cm along +x
``inspire_tilt``    ``TtpSimCorpusInspire   franka_inspire     wrap the hand round a cylinder,
                    Tilt-v0``                                  lift it, roll the wrist to pour
==================  ======================  =================  ================================

A script is a list of :class:`Phase` es computed at reset from the objects' poses; within a phase
the tcp target (world position, yaw about world z, tilt about world x, applied to the tcp's rest
orientation) moves linearly from the previous phase's end, and the hand part of the action is
the phase's. Everything here imports sapien / mani_skill lazily (inside functions).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["Phase", "Scene", "SCENES", "INSPIRE_TILT_ENV_ID", "scene_names"]

INSPIRE_TILT_ENV_ID = "TtpSimCorpusInspireTilt-v0"
ROBOT_BASE = (-0.615, 0.0, 0.0)  # as ManiSkill's panda table tasks
#: panda gripper command: +1 open, -1 closed (the controller's normalised range)
OPEN, CLOSED = (1.0,), (-1.0,)
#: Inspire hand targets, controller order (thumb CMC yaw, thumb CMC pitch, index, middle, ring,
#: pinky MCP; rad, 0 = open): the thumb turned across the palm, then every joint flexed
INSPIRE_OPEN = (-1.2, 0.0, 0.0, 0.0, 0.0, 0.0)
INSPIRE_CLOSED = (-1.2, -0.45, -1.1, -1.1, -1.1, -1.1)
CYLINDER_RADIUS, CYLINDER_HALF_LENGTH = 0.022, 0.05


@dataclass(frozen=True)
class Phase:
    """Move the tcp target to ``position`` (world, m) with ``yaw`` / ``tilt`` (rad) over
    ``steps`` control steps, sending ``hand`` (the action's hand part) throughout."""

    name: str
    steps: int
    position: tuple[float, float, float]
    hand: tuple[float, ...]
    yaw: float = 0.0
    tilt: float = 0.0


@dataclass(frozen=True)
class Scene:
    """One scripted scene: its env, agent, embodiment, instruction and script.

    ``plan(unwrapped_env) -> list[Phase]`` builds the script after reset; ``outcome(unwrapped_env,
    start) -> (success, note)`` judges the episode (``start``: what ``snapshot`` returned after
    reset); ``hand_link(name)`` picks the robot links whose contacts are the hand's.
    """

    name: str
    env_id: str
    robot_uid: str
    embodiment: str
    instruction: str
    plan: Callable
    snapshot: Callable
    outcome: Callable
    hand_link: Callable[[str], bool]
    env_kwargs: tuple = ()


def _p(pose) -> np.ndarray:
    return pose.p[0].detach().cpu().numpy().astype(np.float64)  # [3]


def _yaw(pose) -> float:
    w, x, y, z = pose.q[0].tolist()
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _grasp_yaw(object_yaw: float) -> float:
    """A cube's yaw folded into [-pi/4, pi/4] (4-fold symmetric): the least wrist turn."""
    return (object_yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4


def _panda_hand(name: str) -> bool:
    return name.startswith("panda_hand") or "finger" in name


def _inspire_hand(name: str) -> bool:
    return name.startswith("right_hand_")


# -- pick_cube -----------------------------------------------------------------------------------
def _pick_plan(u) -> list[Phase]:
    c, yaw = _p(u.cube.pose), _grasp_yaw(_yaw(u.cube.pose))
    x, y, z = c.tolist()
    return [Phase("approach", 12, (x, y, z + 0.10), OPEN, yaw),
            Phase("descend", 10, (x, y, z), OPEN, yaw),
            Phase("close", 6, (x, y, z), CLOSED, yaw),
            Phase("lift", 12, (x, y, z + 0.15), CLOSED, yaw)]  # fmt: skip


def _cube_z(u) -> float:
    return float(_p(u.cube.pose)[2])


def _pick_outcome(u, start: float) -> tuple[bool, str]:
    dz = _cube_z(u) - start
    return dz > 0.05, f"the cube rose {dz * 100:.1f} cm (needs > 5)"


# -- stack_cube ----------------------------------------------------------------------------------
def _stack_plan(u) -> list[Phase]:
    a, b = _p(u.cubeA.pose), _p(u.cubeB.pose)
    yaw_a, yaw_b = _grasp_yaw(_yaw(u.cubeA.pose)), _grasp_yaw(_yaw(u.cubeB.pose))
    top = b[2] + 0.045  # the carried cube's centre just above the green cube (2 cm half sizes)
    return [Phase("approach", 10, (a[0], a[1], a[2] + 0.10), OPEN, yaw_a),
            Phase("descend", 8, (a[0], a[1], a[2]), OPEN, yaw_a),
            Phase("close", 6, (a[0], a[1], a[2]), CLOSED, yaw_a),
            Phase("lift", 8, (a[0], a[1], a[2] + 0.10), CLOSED, yaw_a),
            Phase("carry", 12, (b[0], b[1], top + 0.05), CLOSED, yaw_b),
            Phase("lower", 8, (b[0], b[1], top), CLOSED, yaw_b),
            Phase("release", 4, (b[0], b[1], top), OPEN, yaw_b)]  # fmt: skip


def _stack_outcome(u, start) -> tuple[bool, str]:
    ok = bool(u.evaluate()["is_cubeA_on_cubeB"][0])
    return ok, "the red cube is on the green one" if ok else "the red cube is not on the green one"


# -- push_cube -----------------------------------------------------------------------------------
def _push_plan(u) -> list[Phase]:
    x, y, z = _p(u.obj.pose).tolist()
    behind = x - 0.02 - 0.035  # the cube's near face (2 cm half size) minus a clearance
    return [Phase("close", 5, (behind, y, z + 0.10), CLOSED),
            Phase("approach", 10, (behind, y, z + 0.10), CLOSED),
            Phase("descend", 8, (behind, y, z), CLOSED),
            Phase("push", 20, (x + 0.12, y, z), CLOSED)]  # fmt: skip


def _push_outcome(u, start) -> tuple[bool, str]:
    dx = float(_p(u.obj.pose)[0]) - float(start)
    return dx > 0.05, f"the cube moved {dx * 100:.1f} cm along +x (needs > 5)"


# -- inspire_tilt --------------------------------------------------------------------------------
def register_inspire_tilt() -> None:
    """Register :data:`INSPIRE_TILT_ENV_ID`: ManiSkill's table, ``panda_inspire_right`` at its
    rest keyframe, a standing cylinder in front of it and a ``base_camera``."""
    from ttp_rl.envs.robots import panda_inspire  # noqa: F401  (registers the agent)
    from ttp_rl.envs.vulkan import import_sapien

    sapien = import_sapien()
    import torch
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.sensors.camera import CameraConfig
    from mani_skill.utils import sapien_utils
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env
    from mani_skill.utils.scene_builder.table import TableSceneBuilder

    if INSPIRE_TILT_ENV_ID in REGISTERED_ENVS:
        return

    class InspireTiltEnv(BaseEnv):
        SUPPORTED_ROBOTS = ["panda_inspire_right"]

        def __init__(self, *args, robot_uids="panda_inspire_right", **kwargs):
            super().__init__(*args, robot_uids=robot_uids, **kwargs)

        @property
        def _default_sensor_configs(self):
            pose = sapien_utils.look_at(eye=[0.3, 0, 0.6], target=[-0.1, 0, 0.1])
            return [CameraConfig("base_camera", pose=pose, width=128, height=128,
                                 fov=np.pi / 2, near=0.01, far=100)]  # fmt: skip

        @property
        def _default_human_render_camera_configs(self):
            return []

        def _load_agent(self, options):
            super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

        def _load_scene(self, options):
            self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=0.0)
            self.table_scene.build()
            builder = self.scene.create_actor_builder()
            upright = sapien.Pose(q=[math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0])
            builder.add_cylinder_collision(pose=upright, radius=CYLINDER_RADIUS,
                                           half_length=CYLINDER_HALF_LENGTH, density=300)
            material = sapien.render.RenderMaterial(base_color=[0.2, 0.4, 0.9, 1.0])
            builder.add_cylinder_visual(pose=upright, radius=CYLINDER_RADIUS,
                                        half_length=CYLINDER_HALF_LENGTH, material=material)
            builder.initial_pose = sapien.Pose(p=[0, 0, CYLINDER_HALF_LENGTH])
            self.cylinder = builder.build(name="cylinder")

        def _initialize_episode(self, env_idx, options):
            self.table_scene.initialize(env_idx)
            self.agent.reset(self.agent.keyframes["rest"].qpos)
            self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE)))
            xy = (torch.rand(len(env_idx), 2) * 2 - 1) * 0.05  # [B, 2] within +-5 cm
            p = torch.cat([xy, torch.full((len(env_idx), 1), CYLINDER_HALF_LENGTH)], -1)
            self.cylinder.set_pose(sapien.Pose(p=p[0].tolist()))

        def evaluate(self):
            return {}

        def _get_obs_extra(self, info):
            return {}

        def compute_dense_reward(self, obs, action, info):
            return torch.zeros(self.num_envs)

        def compute_normalized_dense_reward(self, obs, action, info):
            return torch.zeros(self.num_envs)

    register_env(INSPIRE_TILT_ENV_ID, max_episode_steps=500)(InspireTiltEnv)


#: the grasp point (tcp target) relative to the cylinder's centre (world, palm down)
INSPIRE_GRASP_OFFSET = (-0.085, 0.0, 0.025)


def _tilt_plan(u) -> list[Phase]:
    c = _p(u.cylinder.pose) + np.asarray(INSPIRE_GRASP_OFFSET)
    x, y, z = c.tolist()
    return [Phase("approach", 12, (x, y, z + 0.08), INSPIRE_OPEN),
            Phase("descend", 10, (x, y, z), INSPIRE_OPEN),
            Phase("close", 26, (x, y, z), INSPIRE_CLOSED),
            Phase("lift", 12, (x, y, z + 0.10), INSPIRE_CLOSED),
            Phase("tilt", 14, (x, y, z + 0.10), INSPIRE_CLOSED, 0.0, -1.2)]  # fmt: skip


def _tilt_snapshot(u) -> float:
    return float(_p(u.cylinder.pose)[2])


def _tilt_outcome(u, start) -> tuple[bool, str]:
    dz = float(_p(u.cylinder.pose)[2]) - start
    w, x, y, z = u.cylinder.pose.q[0].tolist()
    up = 1 - 2 * (x * x + y * y)  # the cylinder axis' world z component
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, up))))
    ok = dz > 0.05 and tilt > 30
    return ok, f"the cylinder rose {dz * 100:.1f} cm and tilted {tilt:.0f} deg (needs > 5, > 30)"


SCENES: dict[str, Scene] = {
    s.name: s
    for s in (
        Scene("pick_cube", "PickCube-v1", "panda", "franka_gripper", "pick up the red cube",
              _pick_plan, _cube_z, _pick_outcome, _panda_hand),
        Scene("stack_cube", "StackCube-v1", "panda", "franka_gripper",
              "stack the red cube on the green cube", _stack_plan, lambda u: None,
              _stack_outcome, _panda_hand),
        Scene("push_cube", "PushCube-v1", "panda", "franka_gripper", "push the cube forward",
              _push_plan, lambda u: float(_p(u.obj.pose)[0]), _push_outcome, _panda_hand),
        Scene("inspire_tilt", INSPIRE_TILT_ENV_ID, "panda_inspire_right", "franka_inspire",
              "tilt the cylinder to pour", _tilt_plan, _tilt_snapshot, _tilt_outcome,
              _inspire_hand),
    )
}  # fmt: skip


def scene_names() -> tuple[str, ...]:
    return tuple(SCENES)
