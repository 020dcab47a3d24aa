"""PickPlaceChips-v1: pinch a fragile chip out of its rack and lay it on a plate without
breaking it.

Port of the paper's PickPlaceChips task (Franka arm + Inspire hand: "picks up a potato chip and
places it on a plate" without crushing it) to ManiSkill3, with the panda arm standing in for the
Franka (:mod:`ttp_rl.envs.robots.panda_inspire`) and the RH56DFTP's 17 cell arrays as the touch
(:mod:`ttp_rl.envs.cell_array`). SAPIEN has no fracture: the chip breaks when the filtered total
contact force on it exceeds its break force (:mod:`ttp_rl.envs.contact_events`). See the class
docstring for the task definition. Importing this module imports sapien / mani_skill and
registers the env ids.
"""

from __future__ import annotations

import math

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402

from ttp_rl.envs.contact_events import ForceFilter, body_load  # noqa: E402
from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays  # noqa: E402
from ttp_rl.envs.robots.panda_inspire import HAND_DRIVEN_JOINTS  # noqa: E402
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.inspire_table import InspireTableTask  # noqa: E402

__all__ = ["PickPlaceChipsEnv", "PickPlaceChipsOODEnv", "PICK_PLACE_CHIPS", "RACK_XY",
           "PLATE_XY", "PLATE_RADIUS", "WAFER"]

PICK_PLACE_CHIPS = TaskSpec(
    name="PickPlaceChips",
    env_id="PickPlaceChips-v1",
    ood_env_id="PickPlaceChipsOOD-v1",
    embodiment="franka_inspire",
    robots=(RobotSpec("panda_inspire_right"),),
    instruction="pick up the chip and put it on the plate without breaking it",
    # 0.2 MPa full scale: a fingertip pinch of ~1-5 N on a few tip cells stays below saturation
    sensors=(SensorSpec("inspire_right", kind="inspire_piezo", pads=inspire_cell_arrays("right"),
                        hand="right", options={"max_pressure": 2.0e5}),),
    metrics=("peak_chip_force", "break_force", "chip_to_plate_dist"),
    control_mode="pd_ee_pose",
    expert="ttp_rl.envs.experts.pick_place_chips:PickPlaceChipsExpert",
    category="contact-rich & fragile",
    paper_task="PickPlaceChips",
    revision=2,  # 2: the hand's target rate-limited (robots.rate_limited; 1: unlimited)
)
#: the rack's nominal centre (x, y) on the table (world; the robot base is at x = -0.615)
RACK_XY = (0.04, 0.0)
#: the plate's centre (x, y) (world) and radius (m)
PLATE_XY = (0.04, -0.16)
PLATE_RADIUS = 0.06
#: the OOD split's second fragile object: a wafer's size ranges (m)
WAFER = {"thickness": (0.006, 0.008), "width": (0.040, 0.045), "bow": (0.001, 0.002)}
SLOT_DEPTH = 0.006  # how deep the chip stands in the rack (m)
_CHIP_COLOR = (0.93, 0.78, 0.38, 1.0)
_BROKEN_COLOR = (0.45, 0.33, 0.15, 1.0)


@register_env("PickPlaceChips-v1", max_episode_steps=200)
class PickPlaceChipsEnv(InspireTableTask, BaseEnv):
    """
    **Task Description:**
    A panda arm with an Inspire hand (palm down) faces a chip standing upright in a slotted rack
    on the table: a thin plate, curved across its width (three thin boxes on an arc), faces to
    the front and back. The hand pinches the chip's upper part between the thumb and the index
    finger, lifts it out of the rack, carries it over the plate and lets it go.

    The chip is fragile: it breaks when the total normal force of the hand's contacts on it,
    smoothed over control steps (``ForceFilter(force_alpha)``), exceeds its break force, drawn
    per episode from ``break_force``. (The rack's, the table's and the plate's support do not
    count: they carry the chip along an edge or a face, the fingertips pinch it.) A broken chip
    turns brown and the episode fails. The four fingers' drives are compliant
    (``hand_stiffness``: the pinch force grows with how far the index is driven past the
    contact; the thumb, the pinch's anvil, keeps the agent's stiff drive), and where the contact
    happens depends on the chip's place in the rack and its thickness, which vary by
    millimetres: the camera does not resolve them, and the break force is not visible at all.
    Only the arrays tell where the chip is and how hard the fingers press. The pinch must be
    firm enough to lift the chip out of its slot (measured: a peak of 4-7 N with the touch
    expert) and below the break force (7.5-11 N); the slot's walls are frictionless (they hold
    the chip upright, never grip it), the chip's surface has friction 1.

    **Randomizations:** the rack's position (+-``position_noise`` m in x and y), the chip's
    thickness, width and height, its curvature and the break force. Drawn when the scene is
    built; it is rebuilt at every reset (``reconfiguration_freq=1``), so an episode depends on
    its seed alone.

    **Success:** the chip lies on the plate (its centre within the plate's radius, below 3 cm
    over the table, the hand no longer touching it) and never broke.
    **Failure:** it broke, or it fell off the table.

    Keyword Args:
        break_force: range of the break force (N), drawn per episode.
        thickness, width, height: ranges of the chip's size (m).
        bow: range of the chip's curvature, as the arc's sagitta across its width (m).
        position_noise: half-range of the rack's x / y jitter (m).
        hand_stiffness, hand_damping: the finger drives' stiffness (N m / rad) and damping.
        force_alpha: the force filter's weight of the newest step (1: unfiltered).
        tactile_noise: read-out noise of the arrays (fraction of saturation).
        second_object: ``"wafer"``: a second fragile object, a thicker, wider and flatter
            wafer (:data:`WAFER`'s sizes replace ``thickness``, ``width`` and ``bow``; the OOD
            split's).

    ``info`` carries ``success``, ``fail``, ``broken``, ``chip_force`` / ``peak_chip_force``
    (the filtered total contact force now / its episode peak, N), ``break_step`` (the control
    step it broke at, -1 if not), ``on_plate``, ``lifted`` (the chip was ever 2 cm above its
    rack position), ``chip_to_plate_dist`` (m) and the privileged ``break_force`` (a learned
    policy and the scripted expert must not read it).
    """

    SUPPORTED_ROBOTS = ["panda_inspire_right"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_spec = PICK_PLACE_CHIPS
    render_eye, render_target = (0.5, 0.5, 0.45), (0.0, -0.05, 0.05)

    def __init__(
        self,
        *args,
        robot_uids: str = "panda_inspire_right",
        break_force: tuple[float, float] = (7.5, 11.0),
        thickness: tuple[float, float] = (0.003, 0.005),
        width: tuple[float, float] = (0.032, 0.038),
        height: tuple[float, float] = (0.040, 0.046),
        bow: tuple[float, float] = (0.002, 0.004),
        position_noise: float = 0.004,
        hand_stiffness: float = 3.0,
        hand_damping: float = 0.3,
        force_alpha: float = 0.5,
        tactile_noise: float = 0.0,
        second_object: str | None = None,
        **kwargs,
    ) -> None:
        for name, (lo, hi) in (("break_force", break_force), ("thickness", thickness),
                               ("width", width), ("height", height), ("bow", bow)):
            if not 0 < lo <= hi:
                raise ValueError(f"PickPlaceChips: {name} must be a range 0 < low <= high, got "
                                 f"{(lo, hi)!r}")
        if second_object not in (None, "wafer"):
            raise ValueError(f"PickPlaceChips: second_object must be None or 'wafer', got "
                             f"{second_object!r}")
        if second_object == "wafer":  # thicker, wider, flatter
            thickness, width, bow = WAFER["thickness"], WAFER["width"], WAFER["bow"]
        if hand_stiffness <= 0 or hand_damping < 0 or position_noise < 0:
            raise ValueError(f"PickPlaceChips: need hand_stiffness > 0, hand_damping >= 0, "
                             f"position_noise >= 0; got {hand_stiffness!r}, {hand_damping!r}, "
                             f"{position_noise!r}")
        self.break_range = tuple(break_force)
        self.thickness, self.width, self.height = tuple(thickness), tuple(width), tuple(height)
        self.bow, self.position_noise = tuple(bow), float(position_noise)
        self.hand_stiffness, self.hand_damping = float(hand_stiffness), float(hand_damping)
        self.force_filter = ForceFilter(force_alpha)
        self.tactile_noise, self.second_object = float(tactile_noise), second_object
        kwargs.setdefault("reconfiguration_freq", 1)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- scene ---------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        self.build_table()
        rng = self._batched_episode_rng[0]
        self.chip_thickness = float(rng.uniform(*self.thickness))
        self.chip_width = float(rng.uniform(*self.width))
        self.chip_height = float(rng.uniform(*self.height))
        self.chip_bow = float(rng.uniform(*self.bow))
        self.break_force = float(rng.uniform(*self.break_range))
        dx, dy = rng.uniform(-self.position_noise, self.position_noise, size=2)
        self.rack_xy = (RACK_XY[0] + float(dx), RACK_XY[1] + float(dy))
        self.chip = self._build_chip()
        self._build_rack()
        builder = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=[0.95, 0.95, 0.95, 1])
        pose = sapien.Pose(q=[math.sqrt(0.5), 0, math.sqrt(0.5), 0])  # the disc's axis along z
        builder.add_cylinder_collision(pose, radius=PLATE_RADIUS, half_length=0.003)
        builder.add_cylinder_visual(pose, radius=PLATE_RADIUS, half_length=0.003, material=mat)
        builder.initial_pose = sapien.Pose(p=[*PLATE_XY, 0.003])
        self.plate = builder.build_kinematic(name="plate")
        self.load_tactile()

    def _chip_segments(self) -> list[tuple[sapien.Pose, list[float]]]:
        """The chip's boxes in its frame (x: its thickness, y: its width, z: up from its bottom
        edge): three segments on an arc of sagitta ``chip_bow`` (a flat cracker: one box)."""
        t, w, h = self.chip_thickness, self.chip_width, self.chip_height
        seg = w / 3
        angle = 2.0 * math.atan2(2.0 * self.chip_bow, w)  # the outer segments' tilt
        out = [(sapien.Pose(p=[0, 0, h / 2]), [t / 2, seg / 2 + 1e-4, h / 2])]
        for side in (-1, 1):
            c = seg / 2 + seg / 2 * math.cos(angle)
            q = [math.cos(side * angle / 2), 0, 0, math.sin(side * angle / 2)]
            pose = sapien.Pose(p=[self.chip_bow, side * c, h / 2], q=q)
            out.append((pose, [t / 2, seg / 2, h / 2]))
        return out

    def _build_chip(self):
        builder = self.scene.create_actor_builder()
        self._chip_mats = []
        surface = sapien.physx.PhysxMaterial(1.0, 1.0, 0.0)  # a dry, rough chip
        for pose, half in self._chip_segments():
            mat = sapien.render.RenderMaterial(base_color=list(_CHIP_COLOR))
            self._chip_mats.append(mat)
            builder.add_box_collision(pose, half_size=half, density=300.0, material=surface)
            builder.add_box_visual(pose, half_size=half, material=mat)
        builder.initial_pose = sapien.Pose(p=[*self.rack_xy, 0.0])
        return builder.build(name="chip")

    def _build_rack(self):
        """Two blocks either side of the chip (in x) with a slot for it, a clearance of 1.5 mm
        plus the chip's bow: it leans a little in its slot."""
        gap = self.chip_thickness + self.chip_bow + 0.003
        builder = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=[0.35, 0.35, 0.4, 1])
        slippery = sapien.physx.PhysxMaterial(0.0, 0.0, 0.0)  # the slot holds, never grips
        for side in (-1, 1):
            pose = sapien.Pose(p=[self.chip_bow / 2 + side * (gap / 2 + 0.01), 0, SLOT_DEPTH / 2])
            half = [0.01, self.chip_width / 2 + 0.01, SLOT_DEPTH / 2]
            builder.add_box_collision(pose, half_size=half, material=slippery)
            builder.add_box_visual(pose, half_size=half, material=mat)
        builder.initial_pose = sapien.Pose(p=[*self.rack_xy, 0.0])
        self.rack = builder.build_static(name="rack")

    # -- episode -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.reset_robot(env_idx)
        for joint in self.agent.robot.active_joints:
            if joint.name in HAND_DRIVEN_JOINTS[2:]:  # compliant fingers; the thumb stays stiff
                joint.set_drive_properties(stiffness=self.hand_stiffness,
                                           damping=self.hand_damping, force_limit=20.0)
        self.chip.set_pose(sapien.Pose(p=[*self.rack_xy, 2e-4]))
        self._chip_px = self.chip._objs[0].find_component_by_type(
            sapien.physx.PhysxRigidDynamicComponent)
        self._robot_bodies = [link._objs[0] for link in self.agent.robot.links]
        self._robot_links = {id(b) for b in self._robot_bodies}
        self.force_filter.reset()
        self.broken, self.break_step, self.lifted, self._step = False, -1, False, 0
        self.reset_tactile(options)

    def on_control_step(self) -> None:
        self._step += 1
        load = body_load(self.step_contacts(), self._chip_px, inv_dt=self.sim_freq,
                         only=self._robot_bodies)
        force = self.force_filter.update(load.total)
        if not self.broken and force > self.break_force:
            self.broken, self.break_step = True, self._step
            for mat in self._chip_mats:
                mat.base_color = list(_BROKEN_COLOR)
        self._hand_touching = any(id(o) in self._robot_links for o in load.others)

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        x, y, z = self._chip_px.entity_pose.p.tolist()
        self.lifted = self.lifted or z > 0.02
        dist = math.hypot(x - PLATE_XY[0], y - PLATE_XY[1])
        touching = getattr(self, "_hand_touching", False)
        on_plate = dist < PLATE_RADIUS and z < 0.03 and not touching
        success = on_plate and not self.broken
        fail = self.broken or z < -0.05
        values = dict(
            success=(success, torch.bool), fail=(fail, torch.bool),
            broken=(self.broken, torch.bool), break_step=(self.break_step, torch.int64),
            chip_force=(self.force_filter.value, torch.float32),
            peak_chip_force=(self.force_filter.peak, torch.float32),
            on_plate=(on_plate, torch.bool), lifted=(self.lifted, torch.bool),
            chip_to_plate_dist=(dist, torch.float32),
            break_force=(self.break_force, torch.float32),
        )
        return {k: torch.tensor([v], dtype=dt) for k, (v, dt) in values.items()}

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose)


@register_env("PickPlaceChipsOOD-v1", max_episode_steps=200)
class PickPlaceChipsOODEnv(PickPlaceChipsEnv):
    """PickPlaceChips-v1's out-of-distribution split: the rack at other places (its jitter
    +-6 mm instead of +-4 mm) and a second fragile object, a wafer (:data:`WAFER`: thicker,
    wider, flatter; the paper: other locations, crispy noodles)."""

    def __init__(self, *args, position_noise=0.006, second_object="wafer", **kwargs) -> None:
        super().__init__(*args, position_noise=position_noise, second_object=second_object,
                         **kwargs)
