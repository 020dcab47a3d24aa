"""VaseWiping-v1: wipe the marks off a vase with a hand-held sponge, pressing within a force band.

Port of the paper's single-hand VaseWiping task (Franka + Inspire hand holding a sponge: wipe the
marks off a vase without pressing too hard) to ManiSkill3, with the panda arm standing in for the
Franka (:mod:`ttp_rl.envs.robots.panda_inspire`), the RH56DFTP's 17 cell arrays as the touch
(:mod:`ttp_rl.envs.cell_array`) and the sponge held by :mod:`ttp_rl.envs.held_tool` (a spring
joint stands in for the grasp). SAPIEN has no soft bodies: the marks are
:class:`~ttp_rl.envs.surface_marks.SurfaceMarks`, removed where the sponge presses within a force
band for a dwell. See the class docstring. Importing this module imports sapien / mani_skill and
registers the env ids.
"""

from __future__ import annotations

import dataclasses
import math

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402
from mani_skill.utils.scene_builder.table import TableSceneBuilder  # noqa: E402

import ttp_rl.envs.robots.panda_inspire  # noqa: E402,F401  (registers the agent)
from ttp_rl.envs.contact_events import ForceFilter, body_load  # noqa: E402
from ttp_rl.envs.held_tool import HeldTool, build_box_tool  # noqa: E402
from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays  # noqa: E402
from ttp_rl.envs.surface_marks import SurfaceMarks  # noqa: E402
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.base import TactileTask  # noqa: E402

__all__ = ["VaseWipingEnv", "VaseWipingOODEnv", "VASE_WIPING", "NOMINAL", "SPONGE_HALF"]

VASE_WIPING = TaskSpec(
    name="VaseWiping",
    env_id="VaseWiping-v1",
    ood_env_id="VaseWipingOOD-v1",
    embodiment="franka_inspire",
    robots=(RobotSpec("panda_inspire_right"),),
    instruction="wipe the marks off the vase without pressing too hard",  # 52 bytes
    sensors=(SensorSpec("inspire_right", kind="inspire_piezo", pads=inspire_cell_arrays("right"),
                        hand="right", options={"max_pressure": 1.0e6}),),
    metrics=("share_removed", "violations", "peak_force", "surface_dz"),
    control_mode="pd_ee_pose",
    expert="ttp_rl.envs.experts.vase_wiping:VaseWipingExpert",
    category="contact-rich & fragile",
    paper_task="VaseWiping",
)
#: the nominal scene (world frame; the robot base at x = -0.615): the lying vase's axis (along y)
#: at (x, z = radius), its nominal radius and length, the marks' positions along the axis (y, m)
#: and their angles about it from the top (rad, > 0 toward +x)
NOMINAL = {"x": 0.03, "y": 0.0, "radius": 0.065, "length": 0.22,
           "mark_y": (-0.06, -0.03, 0.0, 0.03, 0.06), "mark_angle": (0.0,)}
#: the sponge's half-size (m): (thickness along the palm normal, across the palm, along it)
SPONGE_HALF = (0.02, 0.02, 0.016)
SPONGE_MASS = 0.05  # kg
MARK_RADIUS = 0.012  # a sponge contact within this distance (m) wipes a mark
_HIDDEN = sapien.Pose(p=[0.0, 0.0, -5.0])  # where a removed mark's visual goes
_VASE_COLOR, _MARK_COLOR = (0.35, 0.55, 0.75, 1.0), (0.25, 0.18, 0.1, 1.0)


def _check_range(name: str, value, lo_ok: float = 0.0) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not lo_ok <= lo <= hi:
        raise ValueError(f"VaseWiping: {name} must be a range {lo_ok} <= low <= high, got "
                         f"{tuple(value)!r}")
    return lo, hi


@register_env("VaseWiping-v1", max_episode_steps=200)
class VaseWipingEnv(TactileTask, BaseEnv):
    """
    **Task Description:**
    A panda arm with an Inspire hand holds a sponge against its palm (a spring joint stands in for
    the grasp: :mod:`ttp_rl.envs.held_tool`). A vase (a fixed upright cylinder) stands on the table
    with ``len(mark_z) * len(mark_angle)`` dark marks on the side facing the robot. The hand turns
    its palm toward the vase and wipes the marks off: a mark comes off when the sponge's contact
    touches it (within 12 mm) with a total normal force on the vase inside ``force_band`` for
    ``dwell_steps`` consecutive control steps. Harder presses are force-band violations; one above
    ``break_force`` knocks the vase over (fails the episode, like a knocked real vase).

    The vase's radius and its position along the approach vary per episode by centimetres, while
    the band spans a few millimetres of press depth (the arm's stiffness, measured: ~2.5 N/mm):
    the nominal geometry and a 64 px camera do not put the sponge in the band; the palm's cell
    array, which carries the press through the sponge, does.

    **Randomizations:** the vase's radius (``radius``), its axis' x offset (``position_noise``) and
    y offset (``lateral_noise``), drawn when the scene is built (``reconfiguration_freq=1``).

    **Success:** every mark removed.
    **Failure:** the filtered press force exceeded ``break_force`` (the vase knocked over).

    Keyword Args:
        radius: range of the vase's radius (m).
        position_noise: half-range of the vase axis' x jitter (m; x is the approach direction).
        lateral_noise: half-range of its y jitter (m).
        shapes: the surfaces drawn from (uniformly): ``"cylinder"``; the OOD split's unseen
            ``"cone"`` (a tapered vase, its radius shrinking by ``taper`` over its height) and
            ``"board"`` (a flat whiteboard facing the robot at the vase's front).
        taper: the cone's top radius over its bottom radius.
        force_band: ``(low, high)`` total normal force (N) that removes a touched mark.
        dwell_steps: consecutive in-band control steps a mark needs.
        break_force: the filtered force (N) that knocks the vase over.
        camera_size: the base camera's width and height (px).
        tactile_noise: read-out noise of the arrays (fraction of saturation).

    ``info`` carries ``success``, ``fail``, ``share_removed``, ``removed_count``, ``violations``
    (steps with a touched mark above the band), ``press_force`` / ``peak_force`` (the sponge's
    total normal force on the vase, filtered, now / the episode's peak, N), ``broken``, and the
    privileged ``surface_dz`` (the drawn surface's offset from the nominal, m; a policy and the
    expert must not read it). Each event (``mark removed``, ``violation``) is in
    ``self.marks.events`` with its step and force.
    """

    SUPPORTED_ROBOTS = ["panda_inspire_right"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_spec = VASE_WIPING

    def __init__(
        self,
        *args,
        robot_uids: str = "panda_inspire_right",
        radius: tuple[float, float] = (0.05, 0.08),
        position_noise: float = 0.01,
        lateral_noise: float = 0.01,
        shapes: tuple[str, ...] = ("cylinder",),
        taper: float = 0.7,
        force_band: tuple[float, float] = (4.0, 10.0),
        dwell_steps: int = 3,
        break_force: float = 30.0,
        camera_size: int = 128,
        tactile_noise: float = 0.0,
        **kwargs,
    ) -> None:
        self.radius = _check_range("radius", radius, 1e-3)
        shapes = tuple(shapes)
        bad = [s for s in shapes if s not in ("cylinder", "cone", "board")]
        if not shapes or bad:
            raise ValueError(f"VaseWiping: shapes must be a non-empty subset of ('cylinder', "
                             f"'cone', 'board'), got {shapes!r}")
        if not 0.0 < taper <= 1.0:
            raise ValueError(f"VaseWiping: taper must be in (0, 1], got {taper!r}")
        low, high = _check_range("force_band", force_band)
        if not low < high < break_force:
            raise ValueError(f"VaseWiping: need force_band low < high < break_force, got "
                             f"{force_band!r}, break_force={break_force!r}")
        for name, v in (("position_noise", position_noise), ("lateral_noise", lateral_noise),
                        ("tactile_noise", tactile_noise)):
            if not v >= 0:
                raise ValueError(f"VaseWiping: {name} must be >= 0, got {v!r}")
        if int(dwell_steps) < 1 or int(camera_size) < 8:
            raise ValueError(f"VaseWiping: need dwell_steps >= 1 and camera_size >= 8, got "
                             f"{dwell_steps!r}, {camera_size!r}")
        self.shapes, self.taper = shapes, float(taper)
        self.position_noise, self.lateral_noise = float(position_noise), float(lateral_noise)
        self.force_band, self.dwell_steps = (low, high), int(dwell_steps)
        self.break_force, self.camera_size = float(break_force), int(camera_size)
        self.tactile_noise = float(tactile_noise)
        kwargs.setdefault("reconfiguration_freq", 1)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(eye=[-0.25, 0.35, 0.45], target=[0.05, 0.0, 0.15])
        return [CameraConfig("base_camera", pose=pose, width=self.camera_size,
                             height=self.camera_size, fov=np.pi / 2, near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([-0.3, 0.6, 0.5], [0.05, 0.0, 0.15])
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1, near=0.01,
                            far=100)

    def sensor_specs(self) -> tuple[SensorSpec, ...]:
        (arrays,) = self.task_spec.sensors
        return (dataclasses.replace(arrays, noise_std=self.tactile_noise),)

    # -- scene ---------------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[-0.615, 0, 0]))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=0.0)
        self.table_scene.build()
        rng = self._batched_episode_rng[0]
        self.shape = str(self.shapes[int(rng.randint(len(self.shapes)))])
        self.vase_radius = float(rng.uniform(*self.radius))
        dx, dy = rng.uniform(-1, 1, size=2) * (self.position_noise, self.lateral_noise)
        self.vase_xy = (NOMINAL["x"] + float(dx), NOMINAL["y"] + float(dy))
        self.vase = self._build_vase()
        self.mark_points = self._mark_points()  # [M, 3] world (the vase is fixed)
        self.mark_actors = []
        for i, (p, n) in enumerate(self.mark_points):
            builder = self.scene.create_actor_builder()
            mat = sapien.render.RenderMaterial(base_color=list(_MARK_COLOR))
            builder.add_box_visual(half_size=[8e-3, 8e-3, 4e-4], material=mat)
            builder.initial_pose = _mark_pose(p, n)
            self.mark_actors.append(builder.build_kinematic(name=f"mark_{i}"))
        pads = inspire_cell_arrays("right")
        palm = pads[-1]
        self._palm_normal = np.asarray(palm.normal)
        sponge = build_box_tool(
            self.scene, [((SPONGE_HALF[0], 0.0, 0.0), SPONGE_HALF)], mass=SPONGE_MASS,
            name="sponge", color=(0.95, 0.85, 0.3, 1.0))
        links = self.agent.robot.links_map
        seat = _seat_pose(palm.origin, palm.normal, palm.u_axis)
        self.sponge = HeldTool(self.scene, sponge, links[palm.link_name],
                               links["right_hand_wrist_link"], pose_in_link=seat, axis=palm.normal,
                               travel=0.004, stiffness=300.0, preload=0.5)
        self.marks = SurfaceMarks(np.stack([p for p, _ in self.mark_points]), radius=MARK_RADIUS,
                                  force_band=self.force_band, dwell_steps=self.dwell_steps)
        self.load_tactile()

    def _build_vase(self):
        """The fixed surface: the vase (a cylinder / cone lying along y on the table, its top
        ``2 * radius`` high), or a whiteboard (a flat block, its top as high)."""
        builder = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=list(_VASE_COLOR))
        length, r = NOMINAL["length"], self.vase_radius
        if self.shape == "cylinder":  # sapien's cylinders lie along x: turn it onto y
            pose = sapien.Pose(q=[math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
            builder.add_cylinder_collision(pose, radius=r, half_length=length / 2)
            builder.add_cylinder_visual(pose, radius=r, half_length=length / 2, material=mat)
        elif self.shape == "cone":
            _add_convex(builder, _frustum(r, r * self.taper, length), mat)
        else:
            half = [0.08, length / 2, r]
            builder.add_box_collision(half_size=half)
            builder.add_box_visual(half_size=half, material=mat)
        builder.initial_pose = sapien.Pose(p=[self.vase_xy[0], self.vase_xy[1], r])
        return builder.build_kinematic(name="vase")

    def surface_z(self, x: float, y: float) -> float:
        """The surface's top height (world, m) at ``(x, y)`` (the axis' height where it misses)."""
        r = self.vase_radius
        if self.shape == "board":
            return 2.0 * r
        if self.shape == "cone":  # the radius shrinks linearly from -y to +y
            t = (y - self.vase_xy[1]) / NOMINAL["length"] + 0.5
            r = r * (1.0 - (1.0 - self.taper) * min(max(t, 0.0), 1.0))
        dx = x - self.vase_xy[0]
        return self.vase_radius + math.sqrt(max(r * r - dx * dx, 0.0))

    def _mark_points(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The marks' (position, outward normal) ``[3]`` each, world frame."""
        out = []
        r0 = NOMINAL["radius"]
        for a in NOMINAL["mark_angle"]:
            for y0 in NOMINAL["mark_y"]:
                x = self.vase_xy[0] + r0 * math.sin(a)  # same spacing on every shape
                y = self.vase_xy[1] + y0
                z = self.surface_z(x, y)
                if self.shape == "board":
                    n = np.array([0.0, 0.0, 1.0])
                else:
                    n = np.array([x - self.vase_xy[0], 0.0, z - self.vase_radius])
                    n /= np.linalg.norm(n)
                out.append((np.array([x, y, z]), n))
        return out

    # -- episode -------------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.table_scene.initialize(env_idx)
        self.agent.reset(self.agent.keyframes["rest"].qpos)
        self.agent.robot.set_pose(sapien.Pose(p=[-0.615, 0, 0]))
        self.sponge.seat()
        self.marks.reset()
        for (p, n), actor in zip(self.mark_points, self.mark_actors, strict=True):
            actor.set_pose(_mark_pose(p, n))
        self.filter = ForceFilter(alpha=0.5)
        self.press_force, self.broken, self._step = 0.0, False, 0
        self._vase_body = self.vase._objs[0].find_component_by_type(
            sapien.physx.PhysxRigidBodyComponent)
        self.reset_tactile(options)

    def on_control_step(self) -> None:
        """The marks' events from this control step's sponge <-> vase contacts."""
        load = body_load(self.step_contacts(), self._vase_body, inv_dt=self.sim_freq,
                         only=(self.sponge.tool_body,))
        force = self.filter.update(load.total)
        self.press_force = force
        for i in self.marks.update(_fill(load.points), force=force, step=self._step).tolist():
            self.mark_actors[i].set_pose(_HIDDEN)
        if force > self.break_force:
            self.broken = True
        self._step += 1

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        nominal_top = 2.0 * NOMINAL["radius"]
        values = dict(
            success=(self.marks.all_removed and not self.broken, torch.bool),
            fail=(self.broken, torch.bool), broken=(self.broken, torch.bool),
            share_removed=(self.marks.share_removed, torch.float32),
            removed_count=(int(self.marks.removed.sum()), torch.int64),
            violations=(self.marks.violations, torch.int64),
            press_force=(self.press_force, torch.float32),
            peak_force=(self.filter.peak, torch.float32),
            surface_dz=(self.surface_z(*self.vase_xy) - nominal_top, torch.float32),
        )
        return {k: torch.tensor([v], dtype=dt) for k, (v, dt) in values.items()}

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose)


def _mark_pose(p: np.ndarray, n: np.ndarray) -> sapien.Pose:
    """A mark patch's pose: its thin z along the surface normal ``n`` (in the x-z plane)."""
    tilt = math.atan2(n[0], n[2])  # about y
    return sapien.Pose(p=list(p + 4e-4 * n), q=[math.cos(tilt / 2), 0, math.sin(tilt / 2), 0])


def _seat_pose(origin, normal, u_axis) -> sapien.Pose:
    """The sponge frame on the palm: x along the palm normal, y along the array's u, origin on
    the array's face (the sponge's back face lies there)."""
    n, u = np.asarray(normal, np.float64), np.asarray(u_axis, np.float64)
    v = np.cross(n, u)
    rot = np.stack([n, u, v], axis=1)  # columns: the sponge's x, y, z in the link frame
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return sapien.Pose(p=list(origin), q=[w, x, y, z])


def _frustum(r0: float, r1: float, length: float, n: int = 48) -> np.ndarray:
    """``[2n, 3]`` the vertices of a cone frustum along y (radius ``r0`` at ``y = -length / 2``,
    ``r1`` at ``+length / 2``; its convex hull)."""
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([np.cos(t), np.zeros(n), np.sin(t)], -1)
    half = [0.0, length / 2, 0.0]
    return np.concatenate([ring * r0 - half, ring * r1 + half])


def _add_convex(builder, verts: np.ndarray, mat) -> None:
    """A convex collision and visual from vertices (written once per shape under the cache)."""
    import hashlib

    import trimesh

    from ttp_rl.envs.vulkan import cache_dir

    mesh = trimesh.convex.convex_hull(verts)
    key = hashlib.sha256(np.round(verts, 6).tobytes()).hexdigest()[:16]
    path = cache_dir() / "meshes" / f"vase-{key}.obj"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{id(mesh)}.tmp")
        mesh.export(tmp, file_type="obj")
        tmp.replace(path)
    builder.add_convex_collision_from_file(str(path))
    builder.add_visual_from_file(str(path), material=mat)


def _fill(points: np.ndarray, spacing: float = 4e-3) -> np.ndarray:
    """``[N', 3]`` the contact points plus points every ``spacing`` m on the segments between
    them: PhysX reports a patch by its corners, a sponge wipes the patch between."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    out = [pts]
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            k = int(np.linalg.norm(pts[j] - pts[i]) / spacing)
            if k > 0:
                s = np.linspace(0.0, 1.0, k + 2)[1:-1, None]
                out.append(pts[i] + s * (pts[j] - pts[i]))
    return np.concatenate(out)


@register_env("VaseWipingOOD-v1", max_episode_steps=200)
class VaseWipingOODEnv(VaseWipingEnv):
    """VaseWiping-v1's out-of-distribution split: unseen surfaces, a tapered vase (a cone whose
    top radius is 0.7 of its bottom's) and a flat whiteboard, with the same radius range and
    position noise (the paper: unseen vases and a whiteboard)."""

    def __init__(self, *args, shapes=("cone", "board"), **kwargs) -> None:
        super().__init__(*args, shapes=shapes, **kwargs)
