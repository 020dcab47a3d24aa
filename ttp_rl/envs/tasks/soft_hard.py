"""SoftHard-v1: tell a soft object from a look-alike hard one by touch, and sort it.

Port of the paper's SoftHard task (Realman arm + Inspire hand: "picks up a small object in hand,
and places it into one of the two boxes ... according to the softness of the object") to
ManiSkill3 with the panda arm standing in for the Realman (:mod:`ttp_rl.envs.robots.
panda_inspire`) and the RH56DFTP's 17 cell arrays as the touch (:mod:`ttp_rl.envs.cell_array`).
See the class docstring for the task definition. Importing this module imports sapien /
mani_skill and registers the env ids.
"""

from __future__ import annotations

import math

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402

from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays  # noqa: E402
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.inspire_table import InspireTableTask  # noqa: E402

__all__ = ["SoftHardEnv", "SoftHardOODEnv", "SOFT_HARD", "BIN_OFFSETS", "BIN_HALF"]

SOFT_HARD = TaskSpec(
    name="SoftHard",
    env_id="SoftHard-v1",
    ood_env_id="SoftHardOOD-v1",
    embodiment="franka_inspire",
    robots=(RobotSpec("panda_inspire_right"),),
    # 61 bytes: fits the tiny model's 64 text tokens with its begin / end tokens
    instruction="push the object to the far box if soft, the right box if hard",
    # 1 MPa full scale: a hard press (~10-30 N on a few palm cells) stays below saturation
    sensors=(SensorSpec("inspire_right", kind="inspire_piezo", pads=inspire_cell_arrays("right"),
                        hand="right", options={"max_pressure": 1.0e6}),),
    metrics=("object_to_bin_dist", "peak_press_force", "stiffness"),
    control_mode="pd_ee_pose",
    expert="ttp_rl.envs.experts.soft_hard:SoftHardExpert",
    category="vision defect",
    paper_task="SoftHard",
    revision=2,  # 2: the hand's target rate-limited (robots.rate_limited; 1: unlimited)
)
#: the boxes' centres relative to the object's start (x, y) (m): the soft box 20 cm in front
#: of it (away from the robot), the hard box 20 cm to its right (-y); both are squares of
#: half-width BIN_HALF
BIN_OFFSETS = {"soft": (0.2, 0.0), "hard": (0.0, -0.2)}
BIN_HALF = 0.06
#: the object's nominal start (x, y) on the table (world; the robot base is at x = -0.615)
NOMINAL_XY = (0.02, 0.0)
TRAVEL = 0.012  # the spring's stroke (m): the top can sink this far into the bottom
TOP_HEIGHT = 0.015  # the sinking top plate's height (m)
TOP_MASS, BASE_DENSITY = 0.02, 400.0  # kg; kg/m^3 of the bottom body
_COLOR = (0.85, 0.62, 0.35, 1.0)  # one colour for soft and hard


@register_env("SoftHard-v1", max_episode_steps=150)
class SoftHardEnv(InspireTableTask, BaseEnv):
    """
    **Task Description:**
    A panda arm with an Inspire hand (palm down) faces an object on the table. The object is a
    bottom body and a top plate joined by a spring prismatic joint (vertical, a 12 mm stroke):
    per episode it is soft (stiffness drawn from ``soft_stiffness``, ~200 N/m) or hard
    (``hard_stiffness``, >= 5000 N/m), with probability 1/2. Soft and hard objects share their
    shape, size range and colour, and the spring is preloaded by the plate's weight so both rest
    at the top of the stroke: vision cannot tell them apart. The hand presses the object (the
    palm's and fingers' cell arrays feel how the pressure rises with the press), then pushes it
    into the far ("soft", in front of it) or the right ("hard") box, two squares marked on
    the table.

    The paper's robot picks the object up and places it in a box; here it is pushed along the
    table into the box (a rigid-body stand-in whose grasping with the Inspire's convex-hull
    fingers is not measured yet). Touch decides the same way: which box is right follows from
    the stiffness alone.

    **Randomizations:** the object's footprint (half-width ``half_size``), its height
    (``height``), its start position (+-``position_noise`` m around the nominal one), soft or
    hard and the stiffness. Sizes are drawn when the scene is built, and it is rebuilt at every
    reset (``reconfiguration_freq=1``): an episode depends on its seed alone.

    **Success:** the object's footprint inside the correct box (and upright).
    **Failure:** it is inside the wrong box, tipped over (> 45 deg) or off the table.
    **Failure:** it is inside the wrong box, tipped over (> 45 deg) or off the table.

    Keyword Args:
        soft_stiffness, hard_stiffness: ranges of the spring's stiffness (N/m).
        half_size: range of the footprint's half-width (m).
        height: range of the object's height (m).
        shape: ``"box"`` or ``"cylinder"`` (the OOD split's unseen shape).
        position_noise: half-range of the start position's x / y jitter (m).
        tactile_noise: read-out noise of the arrays (fraction of saturation).

    ``info`` carries ``success``, ``fail``, ``object_to_bin_dist`` (to the correct box's
    centre, m), ``press_force`` / ``peak_press_force`` (the spring's force now / the episode's
    peak, N), and the privileged ``is_soft``, ``stiffness`` (a learned policy and the scripted
    expert must not read them).
    """

    SUPPORTED_ROBOTS = ["panda_inspire_right"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_spec = SOFT_HARD

    def __init__(
        self,
        *args,
        robot_uids: str = "panda_inspire_right",
        soft_stiffness: tuple[float, float] = (150.0, 250.0),
        hard_stiffness: tuple[float, float] = (5000.0, 8000.0),
        half_size: tuple[float, float] = (0.022, 0.028),
        height: tuple[float, float] = (0.04, 0.06),
        shape: str = "box",
        position_noise: float = 0.01,
        tactile_noise: float = 0.0,
        **kwargs,
    ) -> None:
        if shape not in ("box", "cylinder"):
            raise ValueError(f"SoftHard: shape must be 'box' or 'cylinder', got {shape!r}")
        for name, (lo, hi) in (("soft_stiffness", soft_stiffness),
                               ("hard_stiffness", hard_stiffness), ("half_size", half_size),
                               ("height", height)):
            if not 0 < lo <= hi:
                raise ValueError(f"SoftHard: {name} must be a range 0 < low <= high, got "
                                 f"{(lo, hi)!r}")
        self.soft_stiffness, self.hard_stiffness = tuple(soft_stiffness), tuple(hard_stiffness)
        self.half_size, self.height = tuple(half_size), tuple(height)
        self.shape, self.position_noise = shape, float(position_noise)
        self.tactile_noise = float(tactile_noise)
        kwargs.setdefault("reconfiguration_freq", 1)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- scene ---------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        self.build_table()
        rng = self._batched_episode_rng[0]
        self.obj_half = float(rng.uniform(*self.half_size))
        self.obj_height = float(rng.uniform(*self.height))
        self.soft = bool(rng.uniform() < 0.5)
        lo, hi = self.soft_stiffness if self.soft else self.hard_stiffness
        self.stiffness = float(rng.uniform(lo, hi))
        self.obj = self._build_object("object")
        for name, color in (("soft", (0.3, 0.6, 0.9, 1)), ("hard", (0.9, 0.45, 0.3, 1))):
            builder = self.scene.create_actor_builder()
            mat = sapien.render.RenderMaterial(base_color=list(color))
            builder.add_box_visual(half_size=[BIN_HALF, BIN_HALF, 5e-4], material=mat)
            dx, dy = BIN_OFFSETS[name]
            builder.initial_pose = sapien.Pose(p=[NOMINAL_XY[0] + dx, NOMINAL_XY[1] + dy, 5e-4])
            builder.build_kinematic(name=f"{name}_box")
        self.load_tactile()

    def _build_object(self, name: str):
        """The squeezable object: a bottom body and a top plate on a vertical spring joint."""
        h, half = self.obj_height, self.obj_half
        bottom = h - TOP_HEIGHT
        builder = self.scene.create_articulation_builder()
        mat = sapien.render.RenderMaterial(base_color=list(_COLOR))
        base = builder.create_link_builder()
        base.set_name(f"{name}_base")
        top = builder.create_link_builder(base)
        top.set_name(f"{name}_top")
        for link, z, hz in ((base, bottom / 2, bottom / 2), (top, TOP_HEIGHT / 2, TOP_HEIGHT / 2)):
            if self.shape == "box":
                link.add_box_collision(sapien.Pose(p=[0, 0, z]), half_size=[half, half, hz])
                link.add_box_visual(sapien.Pose(p=[0, 0, z]), half_size=[half, half, hz],
                                    material=mat)
            else:  # sapien's cylinders lie along x: stand them up
                pose = sapien.Pose(p=[0, 0, z], q=[math.sqrt(0.5), 0, math.sqrt(0.5), 0])
                link.add_cylinder_collision(pose, radius=half, half_length=hz)
                link.add_cylinder_visual(pose, radius=half, half_length=hz, material=mat)
        base.set_mass_and_inertia(BASE_DENSITY * (2 * half) ** 2 * bottom, sapien.Pose(
            p=[0, 0, bottom / 2]), [1e-4, 1e-4, 1e-4])
        top.set_mass_and_inertia(TOP_MASS, sapien.Pose(p=[0, 0, TOP_HEIGHT / 2]),
                                 [1e-5, 1e-5, 1e-5])
        up = [math.sqrt(0.5), 0, -math.sqrt(0.5), 0]  # the joint's x axis along +z
        top.set_joint_name(f"{name}_spring")
        top.set_joint_properties("prismatic", limits=[[-TRAVEL, 0.0]],
                                 pose_in_parent=sapien.Pose(p=[0, 0, bottom], q=up),
                                 pose_in_child=sapien.Pose(q=up), friction=0.0, damping=0.0)
        builder.initial_pose = sapien.Pose(p=[*NOMINAL_XY, 0.0])
        art = builder.build(name=name, fix_root_link=False)
        return art

    # -- episode -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.reset_robot(env_idx)
        rng = self._batched_episode_rng[0]
        dx, dy = rng.uniform(-self.position_noise, self.position_noise, size=2)
        self.start_xy = (NOMINAL_XY[0] + float(dx), NOMINAL_XY[1] + float(dy))
        self.obj.set_pose(sapien.Pose(p=[*self.start_xy, 1e-4]))
        self.obj.set_qpos(torch.zeros(1, 1))
        self.obj.set_qvel(torch.zeros(1, 1))
        joint = self.obj.active_joints[0]
        damping = 2.0 * math.sqrt(self.stiffness * TOP_MASS)  # critically damped
        joint.set_drive_properties(stiffness=self.stiffness, damping=damping)
        # the plate's weight balanced at the top of the stroke: soft and hard rest alike
        joint.set_drive_target(torch.tensor([[TOP_MASS * 9.81 / self.stiffness]]))
        self._spring = joint._objs[0]
        self._base_px = self.obj.root._objs[0]
        self._qpos_px = self.obj._objs[0]
        self.bins = {k: (NOMINAL_XY[0] + dx, NOMINAL_XY[1] + dy)
                     for k, (dx, dy) in BIN_OFFSETS.items()}  # the boxes are fixed
        self.bin_xy = self.bins["soft" if self.soft else "hard"]
        self.peak_force = 0.0
        self.reset_tactile(options)

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        pose = self._base_px.entity_pose
        x, y, z = pose.p.tolist()
        _, qx, qy, _ = pose.q.tolist()
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))  # from upright
        compression = max(0.0, -float(self._qpos_px.qpos[0]))
        force = self.stiffness * compression
        self.peak_force = max(self.peak_force, force)
        def inside(box: tuple[float, float]) -> bool:  # the whole footprint in the box
            lim = BIN_HALF - self.obj_half
            return abs(x - box[0]) < lim and abs(y - box[1]) < lim

        wrong = self.bins["hard" if self.soft else "soft"]
        upright = tilt < math.radians(45)
        success = inside(self.bin_xy) and upright
        fail = (inside(wrong) or not upright or z < -0.05) and not success
        values = dict(
            success=(success, torch.bool), fail=(fail, torch.bool),
            object_to_bin_dist=(math.hypot(x - self.bin_xy[0], y - self.bin_xy[1]),
                                torch.float32),
            press_force=(force, torch.float32), peak_press_force=(self.peak_force, torch.float32),
            is_soft=(self.soft, torch.bool), stiffness=(self.stiffness, torch.float32),
        )
        return {k: torch.tensor([v], dtype=dt) for k, (v, dt) in values.items()}

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose)


@register_env("SoftHardOOD-v1", max_episode_steps=150)
class SoftHardOODEnv(SoftHardEnv):
    """SoftHard-v1's out-of-distribution split: unseen shapes (cylinders) and stiffness values
    (soft 350-500 N/m, hard 2500-4000 N/m; the paper: unseen soft and hard objects)."""

    def __init__(self, *args, shape="cylinder", soft_stiffness=(350.0, 500.0),
                 hard_stiffness=(2500.0, 4000.0), **kwargs) -> None:
        super().__init__(*args, shape=shape, soft_stiffness=soft_stiffness,
                         hard_stiffness=hard_stiffness, **kwargs)
