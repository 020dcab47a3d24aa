"""TactilePlugIn-v1: insert a held plug into a socket by touch (paper task "PlugIn (Gripper)").

Port of the paper's PlugIn task (Franka + DM-Tac visuo-tactile gripper) to ManiSkill3, built on
ManiSkill's PlugCharger-v1 (its plug and socket geometry, its success test). See the class
docstring for the task definition. Importing this module imports sapien / mani_skill (after
:func:`ttp_rl.envs.vulkan.ensure_vulkan`) and registers the env ids.
"""

from __future__ import annotations

import contextlib
import math

from ttp_rl.envs.vulkan import check_assets, import_sapien

sapien = import_sapien()

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.tasks.tabletop.plug_charger import PlugChargerEnv  # noqa: E402
from mani_skill.envs.utils import randomization  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402
from mani_skill.utils.structs.pose import Pose  # noqa: E402

from ttp_rl.envs.env_state import all_finite  # noqa: E402
from ttp_rl.envs.pads import panda_gel_pads  # noqa: E402
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.base import TactileTask  # noqa: E402

__all__ = ["TactilePlugInEnv", "TactilePlugInOODEnv", "PLUG_IN", "PLUG_IN_INSTRUCTION"]

PLUG_IN_INSTRUCTION = "insert the plug into the socket"
#: the task's declaration (its sensor's grid and noise follow the env's keyword arguments)
PLUG_IN = TaskSpec(
    name="PlugIn",
    env_id="TactilePlugIn-v1",
    ood_env_id="TactilePlugInOOD-v1",
    embodiment="franka_gripper",
    robots=(RobotSpec("panda"),),
    instruction=PLUG_IN_INSTRUCTION,
    sensors=(SensorSpec("gel_pads", kind="gripper_gel_pad", pads=panda_gel_pads()),),
    metrics=("obj_to_goal_dist", "obj_to_goal_angle", "insertion_depth"),
    touch_info=("pad_force",),
    control_mode="pd_ee_pose",
    expert="ttp_rl.envs.experts.plug_in:PlugInExpert",
    category="vision defect",
    revision=2,  # 2: the random grasp height (1: the plug gripped at its centre, PlugInAxial)
    paper_task="PlugIn (Gripper)",
)
#: hand -> plug: the tcp grips the plug base's centre from above (plug frame).
_GRIP_OFFSET = (-0.02, 0.0, 0.0)


def _raw_np(pose) -> np.ndarray:
    """float32 ``[1, 7]`` (p, wxyz q) of a sapien pose."""
    return np.concatenate((pose.p, pose.q))[None].astype(np.float32, copy=False)


def _scalar(value, dtype=np.float32) -> torch.Tensor:
    """0-dim tensor of a Python scalar (via numpy: cheaper than ``torch.tensor``, the same
    value)."""
    return torch.from_numpy(np.array(value, dtype))


def _yaw_quat(yaw: torch.Tensor) -> torch.Tensor:
    """``(w, x, y, z)`` quaternions ``[b, 4]`` of rotations by ``yaw [b]`` about +z."""
    half = yaw / 2
    zero = torch.zeros_like(half)
    return torch.stack([half.cos(), zero, zero, half.sin()], dim=-1)


@register_env("TactilePlugIn-v1", max_episode_steps=150)
class TactilePlugInEnv(TactileTask, PlugChargerEnv):
    """
    **Task Description:**
    A Franka (panda) whose parallel gripper carries two DM-Tac-like visuo-tactile gel pads holds
    a two-pin plug and must insert it into a socket. A visual-only plate hangs over the socket's
    mouth, so the base camera does not see the contact: alignment must come from touch.

    **Randomizations:**
    - the socket's position on the XY plane (x in [0.01, 0.1] m, y in [-0.1, 0.1] m) and its yaw
      (pi +- pi/8), by PlugCharger-v1's own randomisation;
    - the plug's start distance in front of the socket mouth (``start_offset_x``: 3-6 cm), so
      the policy must push until it feels the pins enter and the plug seat; the arm starts on
      the socket's axis in y and yaw, as after a coarse visual approach;
    - **the grasp height, which only touch reveals.** The gripper holds the plug base
      ``grasp_height`` = 13 mm above its centre, so the base's top edge crosses the gel pads
      (rows 3-8 of 16 over the draw), plus a deviation ``s`` (``grasp_offset_z`` = +-4 mm,
      uniform per episode), 8x the slots' 0.5 mm clearance. The arm sits where the nominal grasp
      would be aligned, so the plug starts ``s`` off the socket's axis; neither the state (the
      tcp pose) nor a 64 px camera (4 mm is sub-pixel) shows ``s``. The pads' imprint does: the
      edge moves one 1.16 mm taxel row per ~1.2 mm of ``s``. The pads and the plug grip at
      friction 1 (``grip_friction``; gel rubber; with the scene's 0.3 the push slid a plug held
      above the axis down into the slots: 4 of 10 touch-blind insertions, 2 of 10 at
      friction 1). Measured over 100 test episodes per split (seed 0): the observation-only
      expert (:class:`~ttp_rl.envs.experts.plug_in.PlugInExpert`) inserts in 100, with its
      touch zeroed in 19;
    - the robot's joint noise comes with the grasp: the arm is solved by IK for the start pose.

    The former design, the plug gripped at its centre with the pads covering the base's whole
    side (so the imprint does not move with the grasp) and no grasp deviation, is the named
    variant TactilePlugInAxial-v1 (:mod:`ttp_rl.envs.tasks.plug_in_axial`). ``start_offset_yz
    =0.01, start_yaw=0.1`` (+-1 cm, +-0.1 rad) adds a lateral start error that neither the state
    nor the camera resolves either (measured on the former design: 0/10 post-trained successes).

    **Success Conditions:**
    - as PlugCharger-v1: the plug within 5 mm and 0.2 rad of its inserted pose.

    **Failure:**
    - the plug is dropped (its centre falls below ``drop_height``).

    Keyword Args:
        clearance: single-side clearance of the socket's slots (m); PlugCharger's is 0.5 mm.
        socket_color: RGBA of the socket; the OOD variant renders it black.
        occlude_contact: hang the visual-only plate over the socket's mouth.
        tactile_noise: read-out noise of the gel pads (fraction of saturation).
        tactile_grid: ``(H, W)`` taxels per pad.
        start_offset_x: range of the plug's start distance in front of the socket mouth (m).
        start_offset_yz: half-range of the plug's lateral / vertical start offset (m; default 0).
        start_yaw: half-range of the plug's start yaw error (rad; default 0).
        grasp_height: the tcp's nominal height above the plug base's centre (m; 0: the pads
            cover the base's whole 24 mm side, so their imprint does not show the grasp height).
        grasp_offset_z: half-range of the grasp height's deviation ``s`` from nominal, drawn per
            episode (m). The tcp starts where the nominal grasp on the socket axis
            puts it, so the plug starts ``s`` below the axis; ``grasp_shift`` keeps ``s``
            (privileged, for tests).
        grip_friction: friction coefficient of the finger pads and the plug (``None``: the
            scene's 0.3); a gel pad's rubber grips at about 1.

    ``info`` carries ``success``, ``fail``, ``obj_to_goal_dist``, ``obj_to_goal_angle``,
    ``insertion_depth`` (m, along the socket axis, > 0 inside), ``plug_socket_force`` (N),
    ``pad_force`` ``[1, 2, 3]`` (N per pad in the pad frame: normal, u, v), ``grasped``, and the
    privileged ``plug_pose`` / ``goal_pose`` ``[1, 7]`` (p, wxyz q in the robot's root frame; the
    scripted expert reads them, a learned policy must not).
    """

    SUPPORTED_ROBOTS = ["panda", "panda_wristcam"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    drop_height = 0.03
    contact_offset = 2e-3
    task_spec = PLUG_IN

    def __init__(
        self,
        *args,
        robot_uids: str = "panda",
        clearance: float = 5e-4,
        socket_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
        occlude_contact: bool = True,
        tactile_noise: float = 0.0,
        tactile_grid: tuple[int, int] = (16, 12),
        start_offset_x: tuple[float, float] = (0.03, 0.06),
        start_offset_yz: float = 0.0,
        start_yaw: float = 0.0,
        grasp_height: float = 0.013,
        grasp_offset_z: float = 0.004,
        grip_friction: float | None = 1.0,
        **kwargs,
    ) -> None:
        if not clearance > 0:
            raise ValueError(f"TactilePlugIn: clearance must be > 0 m, got {clearance!r}")
        self._clearance = float(clearance)
        self.socket_color = tuple(float(c) for c in socket_color)
        self.occlude_contact = bool(occlude_contact)
        self.tactile_noise = float(tactile_noise)
        self.tactile_grid = tuple(int(g) for g in tactile_grid)
        self.start_offset_x = tuple(float(x) for x in start_offset_x)
        self.start_offset_yz = float(start_offset_yz)
        self.start_yaw = float(start_yaw)
        self.grasp_height, self.grasp_offset_z = float(grasp_height), float(grasp_offset_z)
        self.grip_friction = None if grip_friction is None else float(grip_friction)
        kwargs.setdefault("robot_init_qpos_noise", 0.0)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- scene ---------------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        from mani_skill import PACKAGE_ASSET_DIR

        check_assets(f"{PACKAGE_ASSET_DIR}/robots/panda/panda_v2.urdf", what="TactilePlugIn-v1")
        super()._load_agent(options)

    def _load_scene(self, options: dict):
        super()._load_scene(options)  # table, plug ("charger"), socket ("receptacle")
        for comp in self.receptacle._objs[0].components:
            if isinstance(comp, sapien.render.RenderBodyComponent):
                for shape in comp.render_shapes:
                    for part in getattr(shape, "parts", [shape]):
                        part.material.base_color = list(self.socket_color)
        if self.occlude_contact:
            builder = self.scene.create_actor_builder()
            mat = sapien.render.RenderMaterial(base_color=[0.35, 0.35, 0.4, 1.0])
            builder.add_box_visual(sapien.Pose([0.03, 0.0, 0.0]), [0.05, 0.07, 0.002], material=mat)
            builder.initial_pose = sapien.Pose(p=[0, 0, 0.17])
            self.occluder = builder.build_kinematic(name="occluder")
        # thin features in close contact: a 2 mm contact offset (ManiSkill's default is 2 cm)
        # keeps PhysX from reporting dozens of speculative pairs the sensor would have to skip
        for actor in (self.charger, self.receptacle):
            for shape in (
                actor._objs[0]
                .find_component_by_type(sapien.physx.PhysxRigidBaseComponent)
                .get_collision_shapes()
            ):
                shape.set_contact_offset(self.contact_offset)
        grip = (None if self.grip_friction is None else
                sapien.physx.PhysxMaterial(self.grip_friction, self.grip_friction, 0.0))
        for link in self.agent.robot.get_links():
            if "finger" in link.name:
                for shape in link._objs[0].get_collision_shapes():
                    shape.set_contact_offset(self.contact_offset)
                    if grip is not None:
                        shape.set_physical_material(grip)
        if grip is not None:
            body = self.charger._objs[0].find_component_by_type(
                sapien.physx.PhysxRigidBaseComponent)
            for shape in body.get_collision_shapes():
                shape.set_physical_material(grip)
        self.load_tactile()
        self.tactile = self.tactile_sensors["gel_pads"]
        self._plug_body, self._socket_body = (
            actor._objs[0].find_component_by_type(sapien.physx.PhysxRigidBaseComponent)
            for actor in (self.charger, self.receptacle)
        )
        self._pinocchio = self.agent.robot._objs[0].create_pinocchio_model()
        self._tcp_index = [link.name for link in self.agent.robot.get_links()].index(
            self.agent.ee_link_name
        )

    # -- episode -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        super()._initialize_episode(env_idx, options)  # table, robot rest pose, socket pose, goal
        # ManiSkill's device context, unless it is torch's default already (a torch function
        # mode: it would only add a dispatch to each of the ops below)
        same = torch.get_default_device() == torch.device(self.device)
        with contextlib.nullcontext() if same else torch.device(self.device):
            b = len(env_idx)
            if self.occlude_contact:  # visual only: sapien's pose product is enough
                self.occluder.set_pose(self.receptacle._objs[0].pose * sapien.Pose(p=[0, 0, 0.07]))
            # plug pose: in front of the socket mouth, along the goal's x axis
            goal_p, goal_q = self.goal_pose.p, self.goal_pose.q  # [b, 3], [b, 4]
            goal_yaw = 2 * torch.atan2(goal_q[:, 3], goal_q[:, 0])
            back = randomization.uniform(*self.start_offset_x, size=(b,))
            lat = randomization.uniform(-self.start_offset_yz, self.start_offset_yz, size=(b, 2))
            yaw = goal_yaw + randomization.uniform(-self.start_yaw, self.start_yaw, size=(b,))
            c, s = goal_yaw.cos(), goal_yaw.sin()
            pos = goal_p.clone()
            pos[:, 0] += -back * c - lat[:, 0] * s
            pos[:, 1] += -back * s + lat[:, 0] * c
            pos[:, 2] += lat[:, 1]
            # the grasp's height on the plug: nominal grasp_height + s (s drawn per episode); the
            # tcp starts where the nominal grasp on the socket axis puts it, so the plug starts
            # s below the axis (only its imprint on the pads tells s)
            grip = torch.zeros(b) + self.grasp_height
            if self.grasp_offset_z > 0:
                shift = randomization.uniform(-self.grasp_offset_z, self.grasp_offset_z, size=(b,))
                grip = grip + shift
                pos[:, 2] -= shift
            self.grasp_shift = grip - self.grasp_height  # [b] (m), privileged
            plug_q = _yaw_quat(yaw)
            self.charger.set_pose(Pose.create_from_pq(pos, plug_q))
            self.charger.set_linear_velocity(torch.zeros(b, 3))
            self.charger.set_angular_velocity(torch.zeros(b, 3))
            # arm: IK for the tcp gripping the plug base from above, fingers on the base's sides
            grip_p = [_GRIP_OFFSET[0], _GRIP_OFFSET[1], _GRIP_OFFSET[2] + float(grip[0])]
            tcp_world = self.charger.pose * sapien.Pose(
                p=grip_p, q=[0.0, 1.0, 0.0, 0.0]
            )  # tcp z points down, y along the plug's y
            qpos = self._solve_grasp_ik(tcp_world)
            half_width = float(self._base_size[1])
            qpos[:, -2:] = half_width - 2e-4  # fingers just pressing the base's sides
            self.agent.robot.set_qpos(qpos)
            self.agent.robot.set_qvel(torch.zeros_like(qpos))
        self._goal_sp = self.goal_pose.sp
        self._goal_inv, self._goal_p = self._goal_sp.inv(), self._goal_sp.p  # for evaluate()
        # the panda's base is fixed: its inverse pose and the goal in its frame hold all episode
        self._root_inv = self.agent.robot.root._objs[0].entity_pose.inv()
        self._goal_raw = _raw_np(self._root_inv * self._goal_sp)  # [1, 7]
        self._goal_finite = all_finite(self._goal_raw)
        self.reset_tactile(options)

    def _solve_grasp_ik(self, tcp_world: Pose) -> torch.Tensor:
        """Joint positions ``[1, 9]`` putting the tcp at ``tcp_world`` (pinocchio IK, CPU)."""
        root = self.agent.robot.pose
        target = (root.inv() * tcp_world).sp
        rest = np.asarray(self.agent.keyframes["rest"].qpos, np.float64)
        q, ok, err = self._pinocchio.compute_inverse_kinematics(
            self._tcp_index,
            target,
            initial_qpos=rest,
            active_qmask=[1] * 7 + [0, 0],
            max_iterations=200,
        )
        if not ok:
            raise RuntimeError(
                f"TactilePlugIn: no IK solution for the start grasp at {target} (error {err})"
            )
        return torch.as_tensor(np.asarray(q, np.float32))[None]

    def sensor_specs(self) -> tuple[SensorSpec, ...]:
        """The gel pads, with the env's ``tactile_grid`` and ``tactile_noise``."""
        (pads,) = self.task_spec.sensors
        return (dataclasses.replace(pads, grid=self.tactile_grid, noise_std=self.tactile_noise),)

    # -- stepping ------------------------------------------------------------------------------
    def _metrics(self) -> tuple:
        """``(dist, angle, depth, plug-socket force, grasped, fail, floats)`` of the current
        state: Python floats / bools, and ``floats`` float32 ``[11]``: the four float metrics
        and the plug pose (p, wxyz q in the robot's root frame). CPU physics, one env: sapien's
        C++ poses and numpy are much cheaper than batched torch poses."""
        plug = self.charger._objs[0].pose
        p = plug.p  # [3] float32
        rel = self._goal_inv * plug
        d = p - self._goal_p  # [3] float32
        dist = float(np.sqrt(d.dot(d)))  # = np.linalg.norm(d)
        angle = 2.0 * math.acos(min(1.0, abs(float(rel.q[0]))))
        angle = min(angle, 2 * math.pi - angle)
        depth = float(rel.p[0]) + self._peg_size[0] * 2
        force = self._plug_socket_force()
        in_root = self._root_inv * plug
        pose = (*in_root.p.tolist(), *in_root.q.tolist())
        floats = np.array((dist, angle, depth, force, *pose), np.float32)
        return (
            dist,
            angle,
            depth,
            force,
            all(map((0.5).__lt__, self.tactile.normal_force)),  # both pads press (N)
            float(p[2]) < self.drop_height,
            floats,
        )

    def evaluate(self):
        # ManiSkill's env batch of one on each entry of the unbatched info (views)
        info, _ = self.evaluate_unbatched()
        return {name: value.unsqueeze(0) for name, value in info.items()}

    def evaluate_unbatched(self) -> tuple[dict[str, torch.Tensor], bool]:
        """The task's info without ManiSkill's env batch (:class:`~ttp_rl.envs.env.ManiSkillTactileEnv`'s
        ``info``; :meth:`evaluate` adds the batch), and whether all its float entries are finite.

        ``success``, ``fail``, ``obj_to_goal_dist``, ``obj_to_goal_angle``, ``insertion_depth``,
        ``plug_socket_force`` and ``grasped`` are 0-dim; ``pad_force`` ``[2, 3]``, ``plug_pose`` /
        ``goal_pose`` ``[7]``.
        """
        dist, angle, depth, force, grasped, fail, floats = self._metrics()
        # a sum of float32 values as Python floats: finite iff they all are
        finite = (
            self.tactile.force_finite and self._goal_finite and math.isfinite(sum(floats.tolist()))
        )
        info = dict(
            obj_to_goal_dist=_scalar(dist),
            obj_to_goal_angle=_scalar(angle),
            success=_scalar(dist <= 5e-3 and angle <= 0.2, np.bool_),
            insertion_depth=_scalar(depth),
            plug_socket_force=_scalar(force),
            pad_force=self.tactile.force_rows,  # [2, 3] = force[0]
            grasped=_scalar(grasped, np.bool_),
            fail=_scalar(fail, np.bool_),
            plug_pose=torch.from_numpy(floats[4:]),  # [7]
            goal_pose=torch.from_numpy(self._goal_raw[0].copy()),  # [7]
        )
        return info, finite

    def _plug_socket_force(self) -> float:
        """Norm of the contact force (N) between plug and socket at the last sim step."""
        # a contact's bodies are physx components, not the actors' entities
        plug, socket = self._plug_body, self._socket_body
        x = y = z = 0.0
        for contact in self.tactile_sensors.rest_contacts:  # those on no sensor
            b0, b1 = contact.bodies
            if b0 is plug and b1 is socket:
                sign = 1.0
            elif b1 is plug and b0 is socket:
                sign = -1.0
            else:
                continue
            for pt in contact.points:
                ix, iy, iz = pt.impulse.tolist()
                x, y, z = x + ix * sign, y + iy * sign, z + iz * sign
        return math.hypot(x, y, z) / self.scene.timestep

    def _get_obs_extra(self, info: dict):
        obs = super()._get_obs_extra(info)
        pads = self.tactile.get_obs()
        obs.update(tactile_field=pads["field"].flatten(1), tactile_force=pads["force"].flatten(1))
        return obs


@register_env("TactilePlugInOOD-v1", max_episode_steps=150)
class TactilePlugInOODEnv(TactilePlugInEnv):
    """TactilePlugIn-v1's out-of-distribution split: the socket is rendered black (the paper
    paints it black). Everything else is as TactilePlugIn-v1."""

    def __init__(self, *args, socket_color=(0.02, 0.02, 0.02, 1.0), **kwargs) -> None:
        super().__init__(*args, socket_color=socket_color, **kwargs)

