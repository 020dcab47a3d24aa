"""Peeling-v1: peel a vegetable with a peeler held in the Inspire hand (paper task "Peeling
(Inspire)").

The panda arm (standing in for the paper's Franka, :mod:`ttp_rl.envs.robots.panda_inspire`)
carries the Inspire right hand with the RH56DFTP's 17 cell arrays (:mod:`ttp_rl.envs.cell_array`);
the hand holds a peeler against its palm (:mod:`ttp_rl.envs.held_tool`: a spring joint stands in
for the grasp); the vegetable, its skin patches and the skin's drag are
:class:`~ttp_rl.envs.tasks.peeling.PeelingScene`'s, as PeelingGripper-v1's. Importing this module
imports sapien / mani_skill and registers the env ids.
"""

from __future__ import annotations

import math

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402

import ttp_rl.envs.robots.panda_inspire  # noqa: E402,F401  (registers the agent)
from ttp_rl.envs.held_tool import HeldTool  # noqa: E402
from ttp_rl.envs.peeling_geometry import (  # noqa: E402
    HAND_PEELER,
    TOP_SKIN_THETA,
    VEGETABLE_AXIS,
    VEGETABLE_X,
)
from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays  # noqa: E402
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.inspire_table import ROBOT_BASE, InspireTableTask  # noqa: E402
from ttp_rl.envs.tasks.peeling import PeelingScene  # noqa: E402

__all__ = ["PeelingInspireEnv", "PeelingInspireOODEnv", "PEELING_INSPIRE", "ROOT"]

#: the panda's base (world, m), as SoftHard-v1's / VaseWiping-v1's
ROOT = ROBOT_BASE  # the robot base (world, m): InspireTableTask's
PEELING_INSPIRE = TaskSpec(
    name="Peeling",
    env_id="Peeling-v1",
    ood_env_id="PeelingOOD-v1",
    embodiment="franka_inspire",
    robots=(RobotSpec("panda_inspire_right"),),
    instruction="peel the skin off the vegetable with the peeler",  # 47 bytes
    # 1 MPa full scale, as SoftHard-v1: the held handle bears on the palm along an edge (a
    # cell or two carry the whole press; at 0.2 MPa one cell saturated at 3.1 N, inside the
    # band, measured); a palm cell saturates at 15.7 N, well above the 6 N gouge force
    sensors=(SensorSpec("inspire_right", kind="inspire_piezo", pads=inspire_cell_arrays("right"),
                        hand="right", options={"max_pressure": 1.0e6}),),
    metrics=("peeled_cm", "peeled_share", "violations", "peak_blade_force"),
    score="peeled_cm",  # the paper's measure: cm of skin peeled
    control_mode="pd_ee_pose",
    expert="ttp_rl.envs.experts.peeling_inspire:PeelingInspireExpert",
    category="contact-rich & fragile",
    paper_task="Peeling (Inspire)",
    revision=2,  # 2: the hand's target rate-limited (robots.rate_limited; 1: unlimited)
)
_STEEL, _GRIP = (0.75, 0.75, 0.78, 1.0), (0.15, 0.35, 0.2, 1.0)


@register_env("Peeling-v1", max_episode_steps=300)
class PeelingInspireEnv(PeelingScene, InspireTableTask, BaseEnv):
    """
    **Task Description:**
    A panda arm (for the paper's Franka) with an Inspire right hand holds a peeler against its
    palm and peels a fixed vegetable (a capsule lying along x) palm down: strokes along the
    vegetable's top with the blade pressed on the skin within a force band, column after column
    of the skin grid (the top +-30 deg: the panda + Inspire reaches palm-sideways poses only at
    its joint limits, so the gripper task's side columns are turned onto the top).

    **The peeler** is a handle lying on the palm array and a blade (a thin capsule across the
    palm, along the array's u) ``HAND_PEELER["blade_x"]`` out of the palm under its middle,
    held by :class:`~ttp_rl.envs.held_tool.HeldTool` (a D6 joint locks five axes, a preloaded
    spring pulls the handle into the palm along its normal: 2 N, more than the 0.6 N peeler's
    weight palm down, else the handle floated off the palm and the blade bounced on the skin,
    measured; a rotation spring, ``grip_torsion``, backs the locked rotations). Stroking a
    column, the hand is
    rolled so the palm normal is the column's inward normal: the blade's normal force on the
    skin is then along the held tool's free axis and pushes the handle into the palm, whose
    array reads it (~270 counts per newton summed, over the grip's preload less the
    peeler's weight).

    **Touch decides.** The vegetable's radius and the height of its axis vary per episode (the
    axis up to ``axis_offset`` = 15 mm along the top's normal) while the force band spans about
    a millimetre of press depth (the arm's PD stiffness: 1.7-3.4 N per mm of the tcp's target past
    the contact, measured); neither the state (the tcp pose) nor a
    64 px camera shows them to that precision: only the palm array tells when the blade touches
    and how hard it presses.

    **Randomizations:** the vegetable's radius, length and axis offset
    (:class:`~ttp_rl.envs.tasks.peeling.PeelingScene`); the arm starts at its ``rest`` pose (palm
    down, the blade a few cm above the vegetable).

    **Success:** every patch peeled. **Failure:** the blade gouged the flesh (its force above
    ``gouge_force``).

    Keyword Args:
        tactile_noise: read-out noise of the arrays (fraction of saturation).
        grip_stiffness: the held tool's spring along the palm normal (N/m).
        grip_preload: its pull of the handle into the palm at the seat (N).
        grip_torsion: the grip's rotational stiffness (N m/rad; a rotation spring on the held
            tool's joint, damped at 5% of it per rad/s): the joint's locked rotations alone
            (zero-range limits) chatter under the blade's force 4.5 cm off the palm (measured:
            the peeler tipped up to 37 deg, the force jumping 0-12 N at a still press; at 50
            N m/rad it still tipped 1.5 deg under the skin's drag, and an OOD episode gouged
            where 500 peeled 33 cm, seed 100). Forces along the palm normal are not sprung: they reach the palm through
            the handle.
        skin_theta: the skin grid's span (rad; default the top +-30 deg).
        vegetable_position: its middle's nominal position (world, m).
        **kwargs: :class:`~ttp_rl.envs.tasks.peeling.PeelingScene`'s (the vegetable, the skin,
            thresholds, camera) and ManiSkill's.

    ``info``: :meth:`PeelingScene.skin_info`'s metrics and events (``peeled_cm``,
    ``peeled_share``, ``violations``, ``peeled_now``, ``violation_now``, ``blade_force``, ...),
    ``success``, ``fail``, ``grip_force`` (the handle's total normal force on the hand, N); the
    vegetable's draw (``vegetable_radius``, ``vegetable_shift``), the blade and grip forces are
    privileged (no policy may read them).
    """

    SUPPORTED_ROBOTS = ["panda_inspire_right"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_spec = PEELING_INSPIRE

    def __init__(self, *args, robot_uids: str = "panda_inspire_right",
                 tactile_noise: float = 0.0, grip_stiffness: float = 1000.0,
                 grip_preload: float = 2.0, grip_torsion: float = 500.0,
                 skin_theta=TOP_SKIN_THETA,
                 vegetable_position=(VEGETABLE_X, *VEGETABLE_AXIS), **kwargs) -> None:
        self.tactile_noise = float(tactile_noise)
        if not self.tactile_noise >= 0:
            raise ValueError(f"Peeling: tactile_noise must be >= 0, got {tactile_noise!r}")
        self.grip_stiffness, self.grip_preload = float(grip_stiffness), float(grip_preload)
        if not self.grip_stiffness > 0 or not self.grip_preload >= 0:
            raise ValueError(f"Peeling: need grip_stiffness > 0 N/m and grip_preload >= 0 N, got "
                             f"{grip_stiffness!r}, {grip_preload!r}")
        self.grip_torsion = float(grip_torsion)
        if not self.grip_torsion >= 0:
            raise ValueError(f"Peeling: grip_torsion must be >= 0 N m/rad, got {grip_torsion!r}")
        super().__init__(*args, robot_uids=robot_uids, skin_theta=skin_theta,
                         vegetable_position=vegetable_position, **kwargs)

    # -- scene ---------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        self.build_table()
        self.build_vegetable()
        palm = inspire_cell_arrays("right")[-1]
        self.peeler = self._build_peeler()
        links = self.agent.robot.links_map
        travel = max(0.004, 1.5 * self.grip_preload / self.grip_stiffness)
        self.held = HeldTool(self.scene, self.peeler, links[palm.link_name],
                             links["right_hand_wrist_link"], pose_in_link=_seat(palm),
                             axis=palm.normal, travel=travel, stiffness=self.grip_stiffness,
                             preload=self.grip_preload)
        if self.grip_torsion > 0:
            self.held.drive._objs[0].set_drive_property_slerp(self.grip_torsion,
                                                             0.05 * self.grip_torsion)
        self._blade_body = self.held.tool_body
        self._hand_bodies = tuple(link._objs[0] for link in self.agent.robot.get_links()
                                  if link.name.startswith("right_hand_"))
        self.load_tactile()

    def _build_peeler(self):
        """The peeler in its seat frame (x out of the palm, y across it, z toward the fingers):
        a handle box on the palm, a stem (visual) and the blade, a capsule along y."""
        hh, bx = HAND_PEELER["handle_half"], HAND_PEELER["blade_x"]
        br, bh = HAND_PEELER["blade_radius"], HAND_PEELER["blade_half"]
        grip = sapien.physx.PhysxMaterial(1.0, 1.0, 0.0)
        blade = sapien.physx.PhysxMaterial(self.blade_friction, self.blade_friction, 0.0)
        steel = sapien.render.RenderMaterial(base_color=list(_STEEL))
        handle = sapien.render.RenderMaterial(base_color=list(_GRIP))
        builder = self.scene.create_actor_builder()
        at = sapien.Pose(p=[hh[0], 0.0, 0.0])
        builder.add_box_collision(at, list(hh), material=grip)
        builder.add_box_visual(at, list(hh), material=handle)
        along_y = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]  # a capsule's x axis -> y
        builder.add_capsule_collision(sapien.Pose(p=[bx, 0.0, 0.0], q=along_y), br, bh,
                                      material=blade)
        builder.add_capsule_visual(sapien.Pose(p=[bx, 0.0, 0.0], q=along_y), br, bh,
                                   material=steel)
        stem = (bx - 2 * hh[0] - br) / 2  # the frame joining the blade's ends to the handle
        for y in (-bh, bh):
            builder.add_box_visual(sapien.Pose(p=[2 * hh[0] + stem, y, 0.0]),
                                   [stem, 0.0015, 0.003], material=steel)
        builder.set_mass_and_inertia(HAND_PEELER["mass"], sapien.Pose(p=[hh[0], 0.0, 0.0]),
                                     list(HAND_PEELER["inertia"]))
        builder.initial_pose = sapien.Pose(p=[0.0, 0.3, 0.3])
        return builder.build(name="peeler")

    # -- episode -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.reset_robot(env_idx)
        self.held.seat()
        self.grip_force = 0.0
        self.reset_skin()
        self.reset_tactile(options)

    def on_control_step(self) -> None:
        super().on_control_step()  # the blade on the skin (PeelingScene)
        load = self.held.grip_load(self.step_contacts(), inv_dt=self.sim_freq,
                                   hand_bodies=self._hand_bodies)
        self.grip_force = load.total

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        values = self.skin_info()
        values["success"] = (self.skin.all_removed, torch.bool)
        values["fail"] = (self.gouged, torch.bool)
        values["grip_force"] = (self.grip_force, torch.float32)
        return {k: torch.tensor([v], dtype=dt) for k, (v, dt) in values.items()}

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose)


def _seat(palm) -> sapien.Pose:
    """The peeler's seat on the palm array: x along its normal, y along its u, origin on its
    face (the handle's back face lies there)."""
    from scipy.spatial.transform import Rotation

    n, u = np.asarray(palm.normal, np.float64), np.asarray(palm.u_axis, np.float64)
    rot = np.stack([n, u, np.cross(n, u)], axis=1)
    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return sapien.Pose(p=list(palm.origin), q=[w, x, y, z])


@register_env("PeelingOOD-v1", max_episode_steps=300)
class PeelingInspireOODEnv(PeelingInspireEnv):
    """Peeling-v1's out-of-distribution split: thicker, longer vegetables (a cucumber's radius
    2.5-2.8 cm against 2.0-2.4 cm, 14-16 cm of skin against 11-13 cm; the paper: unseen carrots
    and cucumbers), as PeelingGripperOOD-v1. Everything else is as Peeling-v1."""

    def __init__(self, *args, radius=(0.025, 0.028), length=(0.14, 0.16), **kwargs) -> None:
        super().__init__(*args, radius=radius, length=length, **kwargs)
