"""PeelingGripper-v1: peel a vegetable with a peeler held in the gel-pad gripper (paper task
"Peeling (Gripper)").

The panda's parallel gripper with its DM-Tac-like gel pads (as TactilePlugIn-v1) holds a peeler
from the episode's start; the vegetable, its skin patches and the drag are
:class:`~ttp_rl.envs.tasks.peeling.PeelingScene`'s. Importing this module imports sapien /
mani_skill and registers the env ids.
"""

from __future__ import annotations

import dataclasses
import math

from ttp_rl.envs.vulkan import check_assets, import_sapien

sapien = import_sapien()

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402
from mani_skill.utils.scene_builder.table import TableSceneBuilder  # noqa: E402

from ttp_rl.envs.pads import panda_gel_pads  # noqa: E402
from ttp_rl.envs.peeling_geometry import (  # noqa: E402
    NOMINAL_LENGTH,
    NOMINAL_RADIUS,
    PEELER,
    ROBOT_ROOT,
    SKIN_THETA,
    VEGETABLE_X,
    blade_tcp_position,
)
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.base import TactileTask  # noqa: E402
from ttp_rl.envs.tasks.peeling import PeelingScene  # noqa: E402

__all__ = ["PeelingGripperEnv", "PeelingGripperOODEnv", "PEELING_GRIPPER"]

PEELING_GRIPPER = TaskSpec(
    name="PeelingGripper",
    env_id="PeelingGripper-v1",
    ood_env_id="PeelingGripperOOD-v1",
    embodiment="franka_gripper",
    robots=(RobotSpec("panda"),),
    instruction="peel the skin off the vegetable with the peeler",
    sensors=(SensorSpec("gel_pads", kind="gripper_gel_pad", pads=panda_gel_pads()),),
    metrics=("peeled_cm", "peeled_share", "violations", "peak_blade_force"),
    score="peeled_cm",  # the paper's measure: cm of skin peeled
    touch_info=("pad_force",),
    control_mode="pd_ee_pose",
    expert="ttp_rl.envs.experts.peeling:PeelingGripperExpert",
    category="contact-rich & fragile",
    paper_task="Peeling (Gripper)",
)
_DOWN = (0.0, 1.0, 0.0, 0.0)  # (w, x, y, z): the tcp pointing down (z = world -z)


def _tcp_pose(x: float, theta: float, standoff: float) -> sapien.Pose:
    """The tcp pose putting the blade ``standoff`` outside the nominal vegetable's column
    ``theta`` at ``x`` (:func:`~ttp_rl.envs.peeling_geometry.blade_tcp_position`)."""
    roll = sapien.Pose(q=[math.cos(theta / 2), math.sin(theta / 2), 0.0, 0.0])
    p = blade_tcp_position(x, theta, standoff, NOMINAL_RADIUS)
    return sapien.Pose(p=p.tolist(), q=(roll * sapien.Pose(q=list(_DOWN))).q.tolist())


@register_env("PeelingGripper-v1", max_episode_steps=300)
class PeelingGripperEnv(PeelingScene, TactileTask, BaseEnv):
    """
    **Task Description:**
    A Franka (panda) whose parallel gripper carries two DM-Tac-like gel pads holds a peeler (a
    handle between the pads, a blade edge 5 cm below the fingertips) beside a fixed vegetable (a
    capsule lying along x) and peels its skin: strokes along the vegetable with the blade pressed
    on it within a force band, column after column of the skin grid.

    **Touch decides.** The blade's normal force on the vegetable lies along the fingers' closing
    axis (the blade edge is tangent to the skin column it strokes, the tcp rolled to the
    column's angle), so it pushes the held handle into one pad and off the other: the pads'
    difference of pressure is the blade force. The vegetable's radius and its axis's lateral
    position vary per episode by more than the force band tolerates in depth (see the measured
    compliance in the config), and neither the state (the tcp pose) nor a 64 px camera shows
    them: only the pads tell when the blade touches and how hard it presses.

    **Randomizations:** the vegetable's radius, length and axis offset
    (:class:`~ttp_rl.envs.tasks.peeling.PeelingScene`); the arm starts by IK with the blade
    ``start_standoff`` outside the nominal vegetable's first column.

    **Success:** every patch of the grid peeled. **Failure:** the blade gouged the flesh (its
    force above ``gouge_force``), or the peeler dropped out of the grip.

    Keyword Args:
        tactile_noise: read-out noise of the gel pads (fraction of saturation).
        tactile_grid: ``(H, W)`` taxels per pad.
        start_standoff: the blade's start distance outside the nominal vegetable (m).
        grip_friction: friction coefficient of the finger pads and the handle.
        grip_torsion: the grip's rotational stiffness (N m/rad; a rotation-only spring between
            the tcp and the handle, damped at 5% of it per rad/s): gel pads conform to a
            handle's ridges, which rigid box contacts cannot (without it the skin's drag swings
            the peeler 57 deg about the grip axis within one stroke). Forces are not sprung: they
            reach the hand through the pads.
        **kwargs: :class:`~ttp_rl.envs.tasks.peeling.PeelingScene`'s (the vegetable, the skin,
            thresholds, camera) and ManiSkill's.

    ``info``: :meth:`PeelingScene.skin_info`'s metrics and events (``peeled_cm``,
    ``peeled_share``, ``violations``, ``peeled_now``, ``violation_now``, ``blade_force``, ...),
    ``success``, ``fail``, ``pad_force`` ``[2, 3]``; the vegetable's draw (``vegetable_radius``,
    ``vegetable_shift``) and the blade force are privileged (no policy may read them).
    """

    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_spec = PEELING_GRIPPER

    def __init__(self, *args, robot_uids: str = "panda", tactile_noise: float = 0.0,
                 tactile_grid: tuple[int, int] = (16, 12), start_standoff: float = 0.02,
                 grip_friction: float = 1.0, grip_torsion: float = 100.0, **kwargs) -> None:
        self.tactile_noise = float(tactile_noise)
        self.tactile_grid = tuple(int(g) for g in tactile_grid)
        self.start_standoff = float(start_standoff)
        if not 0.0 <= self.start_standoff <= 0.05:
            raise ValueError(f"PeelingGripper: start_standoff must be in [0, 0.05] m, got "
                             f"{start_standoff!r}")
        self.grip_friction, self.grip_torsion = float(grip_friction), float(grip_torsion)
        if not self.grip_torsion >= 0:
            raise ValueError(f"PeelingGripper: grip_torsion must be >= 0 N m/rad, got "
                             f"{grip_torsion!r}")
        if not self.grip_friction > 0:
            raise ValueError(f"PeelingGripper: grip_friction must be > 0, got {grip_friction!r}")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    def sensor_specs(self) -> tuple[SensorSpec, ...]:
        (pads,) = self.task_spec.sensors
        return (dataclasses.replace(pads, grid=self.tactile_grid, noise_std=self.tactile_noise),)

    # -- scene ---------------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        from mani_skill import PACKAGE_ASSET_DIR

        check_assets(f"{PACKAGE_ASSET_DIR}/robots/panda/panda_v2.urdf", what="PeelingGripper-v1")
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_ROOT)))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=0.0)
        self.table_scene.build()
        self.build_vegetable()
        grip = sapien.physx.PhysxMaterial(self.grip_friction, self.grip_friction, 0.0)
        blade = sapien.physx.PhysxMaterial(self.blade_friction, self.blade_friction, 0.0)
        builder = self.scene.create_actor_builder()
        steel = sapien.render.RenderMaterial(base_color=[0.75, 0.75, 0.78, 1.0])
        handle = sapien.render.RenderMaterial(base_color=[0.15, 0.35, 0.2, 1.0])
        hh, hc = PEELER["handle_half"], PEELER["handle_centre"]
        builder.add_box_collision(sapien.Pose(p=list(hc)), list(hh), material=grip)
        builder.add_box_visual(sapien.Pose(p=list(hc)), list(hh), material=handle)
        bc, br, bh = PEELER["blade_centre"], PEELER["blade_radius"], PEELER["blade_half"]
        along_z = [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]  # a capsule's x axis -> z
        builder.add_capsule_collision(sapien.Pose(p=list(bc), q=along_z), br, bh, material=blade)
        builder.add_capsule_visual(sapien.Pose(p=list(bc), q=along_z), br, bh, material=steel)
        neck_y = (hh[1] + bc[1]) / 2  # the frame joining the blade to the handle (visual)
        builder.add_box_visual(sapien.Pose(p=[0.0, neck_y, bc[2] - bh]),
                               [0.003, (bc[1] - hh[1]) / 2, 0.002], material=steel)
        builder.add_box_visual(sapien.Pose(p=[0.0, 0.0, (hc[2] + hh[2] + bc[2] - bh) / 2]),
                               [0.003, 0.003, (bc[2] - bh - hc[2] - hh[2]) / 2 + 0.002],
                               material=steel)
        builder.set_mass_and_inertia(PEELER["mass"], sapien.Pose(p=list(hc)), [2e-5, 2e-5, 5e-6])
        builder.initial_pose = sapien.Pose(p=[0.0, 0.3, 0.3])
        self.peeler = builder.build(name="peeler")
        self._blade_body = self.peeler._objs[0].find_component_by_type(
            sapien.physx.PhysxRigidDynamicComponent)
        for link in self.agent.robot.get_links():
            if "finger" in link.name:
                for shape in link._objs[0].get_collision_shapes():
                    shape.set_physical_material(grip)
        # the grip's rotational stiffness: gel pads conform to a handle's ridges, which rigid box
        # contacts cannot; a rotation-only spring between the tcp and the handle (no linear
        # stiffness: every force on the peeler still reaches the hand through the pads)
        drive = self.scene.create_drive(self.agent.tcp, sapien.Pose(), self.peeler, sapien.Pose())
        drive._objs[0].set_drive_property_slerp(self.grip_torsion, 0.05 * self.grip_torsion)
        self.load_tactile()
        self.tactile = self.tactile_sensors["gel_pads"] if self.tactile_enabled else None
        self._pinocchio = self.agent.robot._objs[0].create_pinocchio_model()
        self._tcp_index = [link.name for link in self.agent.robot.get_links()].index(
            self.agent.ee_link_name)

    # -- episode -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.table_scene.initialize(env_idx)
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_ROOT)))
        # the blade outside the nominal vegetable's first column, at its skin's nominal start
        x0 = VEGETABLE_X - NOMINAL_LENGTH / 2
        tcp = _tcp_pose(x0, SKIN_THETA[0], self.start_standoff)
        qpos = self._solve_ik(tcp)
        qpos[:, -2:] = PEELER["handle_half"][1] - 2e-4  # the fingers pressing the handle
        self.agent.robot.set_qpos(qpos)
        self.agent.robot.set_qvel(torch.zeros_like(qpos))
        self.peeler.set_pose(tcp)  # the peeler's frame is the tcp's at the grasp
        self.peeler.set_linear_velocity(torch.zeros(1, 3))
        self.peeler.set_angular_velocity(torch.zeros(1, 3))
        self.reset_skin()
        self.reset_tactile(options)

    def _solve_ik(self, tcp_world: sapien.Pose) -> torch.Tensor:
        """Joint positions ``[1, 9]`` putting the tcp at ``tcp_world`` (pinocchio IK)."""
        target = sapien.Pose(p=[-c for c in ROBOT_ROOT]) * tcp_world  # world -> the robot's root
        rest = np.asarray(self.agent.keyframes["rest"].qpos, np.float64)
        q, ok, err = self._pinocchio.compute_inverse_kinematics(
            self._tcp_index, target, initial_qpos=rest, active_qmask=[1] * 7 + [0, 0],
            max_iterations=200)
        if not ok:
            raise RuntimeError(f"PeelingGripper: no IK solution for the start pose {target} "
                               f"(error {err})")
        return torch.as_tensor(np.asarray(q, np.float32))[None]

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        values = self.skin_info()
        dropped = float(self._blade_body.entity_pose.p[2]) < 0.03
        values["success"] = (self.skin.all_removed, torch.bool)
        values["fail"] = (self.gouged or dropped, torch.bool)
        info = {k: torch.tensor([v], dtype=dt) for k, (v, dt) in values.items()}
        info["pad_force"] = (self.tactile.force if self.tactile is not None
                             else torch.zeros(1, 2, 3))
        return info

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose)


@register_env("PeelingGripperOOD-v1", max_episode_steps=300)
class PeelingGripperOODEnv(PeelingGripperEnv):
    """PeelingGripper-v1's out-of-distribution split: thicker, longer vegetables (a cucumber's
    radius 2.5-2.8 cm against 2.0-2.4 cm, 14-16 cm of skin against 11-13 cm; the paper: unseen
    carrots and cucumbers). Everything else is as PeelingGripper-v1."""

    def __init__(self, *args, radius=(0.025, 0.028), length=(0.14, 0.16), **kwargs) -> None:
        super().__init__(*args, radius=radius, length=length, **kwargs)
