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

import math

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402

from ttp_rl.envs.contact_events import ForceFilter, body_load  # noqa: E402
from ttp_rl.envs.held_tool import HeldTool, build_box_tool  # noqa: E402
from ttp_rl.envs.robots.inspire_arrays import inspire_cell_arrays  # noqa: E402
from ttp_rl.envs.surface_marks import SurfaceMarks  # noqa: E402
from ttp_rl.envs.task_spec import RobotSpec, SensorSpec, TaskSpec  # noqa: E402
from ttp_rl.envs.tasks.inspire_table import InspireTableTask  # noqa: E402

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
    revision=2,  # 2: the hand's target rate-limited (robots.rate_limited; 1: unlimited)
)
#: the nominal scene (world frame; the robot base at x = -0.615): the lying vase's axis (along y)
#: at (x, z = radius), its nominal radius and length, the marks' positions along the axis (y, m)
#: and their angles about it from the top (rad, > 0 toward +x)
NOMINAL = {"x": 0.03, "y": 0.0, "radius": 0.065, "length": 0.22,
           "mark_y": (-0.06, -0.03, 0.0, 0.03, 0.06), "mark_angle": (0.0,)}
#: the sponge's half-size (m): (thickness along the palm normal, across the palm, along it)
SPONGE_HALF = (0.02, 0.02, 0.016)
SPONGE_MASS = 0.05  # kg
SPONGE_FRICTION = 0.4  # a wet sponge on glazed ceramic
MARK_RADIUS = 1e-6  # the wiped points are the covered marks themselves (m)
_HIDDEN = sapien.Pose(p=[0.0, 0.0, -5.0])  # where a removed mark's visual goes
_VASE_COLOR, _MARK_COLOR = (0.35, 0.55, 0.75, 1.0), (0.25, 0.18, 0.1, 1.0)


def _check_range(name: str, value, lo_ok: float = 0.0) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not lo_ok <= lo <= hi:
        raise ValueError(f"VaseWiping: {name} must be a range {lo_ok} <= low <= high, got "
                         f"{tuple(value)!r}")
    return lo, hi


@register_env("VaseWiping-v1", max_episode_steps=120)
class VaseWipingEnv(InspireTableTask, BaseEnv):
    """
    **Task Description:**
    A panda arm with an Inspire hand holds a sponge against its palm (a spring joint stands in for
    the grasp: :mod:`ttp_rl.envs.held_tool`; the palm array carries the sponge's press). A vase
    (a fixed cylinder) lies on its side on the table, its axis along y, with five dark marks in a
    row along its top. The hand wipes them off, palm down: a mark comes off when the sponge's face
    covers it (inside the face's footprint, within ``conform`` of its plane) while the sponge's
    total normal force on the vase lies inside ``force_band``, for ``dwell_steps`` consecutive
    control steps (:class:`~ttp_rl.envs.surface_marks.SurfaceMarks`). Every control step with the
    force above the band is a violation; above ``break_force`` the vase is knocked over and the
    episode fails. (The vase lies down because the panda + Inspire reached the palm-sideways
    poses an upright vase needs only at its joint limits, measured.)

    The vase's radius varies per episode, so its top's height varies by +-3 cm, while the band
    spans about 3 mm of press depth (the arm's PD stiffness, measured: ~1.8 N per mm the tcp's
    target lies below the contact): the nominal geometry and a 64 px camera (~1.5 cm a pixel at
    the vase) do not put the sponge in the band; the palm array (~270 counts per newton) does.

    **Randomizations:** the vase's radius (``radius``), its axis' x offset (``position_noise``) and
    y offset (``lateral_noise``), drawn when the scene is built (``reconfiguration_freq=1``): an
    episode depends on its seed alone.

    **Success:** every mark removed and the vase not knocked over.
    **Failure:** the filtered press force exceeded ``break_force`` (the vase knocked over).

    Keyword Args:
        radius: range of the vase's radius (m); the top lies ``2 * radius`` high.
        position_noise: half-range of the vase axis' x jitter (m, across the axis).
        lateral_noise: half-range of its y jitter (m, along the axis).
        shapes: the surfaces drawn from (uniformly): ``"cylinder"``; the OOD split's unseen
            ``"cone"`` (a tapered vase lying on its side, its top sloping along the axis) and
            ``"board"`` (a flat whiteboard on a block, its top ``2 * radius`` high).
        taper: the cone's small-end radius over its large-end radius.
        force_band: ``(low, high)`` total normal force (N) that removes a covered mark.
        dwell_steps: consecutive in-band control steps a mark needs.
        break_force: the filtered force (N) that knocks the vase over.
        conform: how far (m) a mark may lie from the sponge's face plane, inside its footprint,
            and be wiped (the sponge's give; the rigid stand-in has none).
        camera_eye, camera_target: the base camera's position and the point it looks at (world,
            m); its size is ManiSkill's ``sensor_configs`` (the recipes: 64 px).
        tactile_noise: read-out noise of the arrays (fraction of saturation).

    ``info`` carries ``success``, ``fail``, ``share_removed``, ``removed_count``, ``violations``
    (control steps with the press above the band), ``mark_violations`` (those over a mark still
    on), ``press_force`` / ``peak_force`` (the sponge's total normal force on the vase, filtered,
    now / the episode's peak, N), ``broken``, and the privileged ``surface_dz`` (the top's height
    over the nominal one, m; a policy and the expert must not read it); this step's events:
    ``removed_now`` (marks removed), ``band_violation`` (the press above the band). Every event
    (``removed``,
    ``violation`` (over a mark), ``band_violation``, ``break``) is in ``self.marks.events`` with
    its control step and force.
    """

    SUPPORTED_ROBOTS = ["panda_inspire_right"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_spec = VASE_WIPING
    render_eye, render_target = (-0.3, 0.6, 0.5), (0.05, 0.0, 0.15)

    def __init__(
        self,
        *args,
        robot_uids: str = "panda_inspire_right",
        radius: tuple[float, float] = (0.05, 0.08),
        position_noise: float = 0.01,
        lateral_noise: float = 0.01,
        shapes: tuple[str, ...] = ("cylinder",),
        taper: float = 0.85,
        force_band: tuple[float, float] = (4.0, 10.0),
        dwell_steps: int = 3,
        break_force: float = 30.0,
        conform: float = 0.003,
        camera_eye: tuple[float, float, float] = (-0.25, 0.35, 0.45),
        camera_target: tuple[float, float, float] = (0.05, 0.0, 0.15),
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
        if int(dwell_steps) < 1:
            raise ValueError(f"VaseWiping: dwell_steps must be >= 1, got {dwell_steps!r}")
        for name, v in (("camera_eye", camera_eye), ("camera_target", camera_target)):
            if len(v) != 3 or not all(math.isfinite(float(c)) for c in v):
                raise ValueError(f"VaseWiping: {name} must be 3 finite coordinates, got {v!r}")
        self.camera_eye, self.camera_target = list(map(float, camera_eye)), list(
            map(float, camera_target))
        self.shapes, self.taper = shapes, float(taper)
        self.position_noise, self.lateral_noise = float(position_noise), float(lateral_noise)
        self.force_band, self.dwell_steps = (low, high), int(dwell_steps)
        self.break_force = float(break_force)
        self.tactile_noise = float(tactile_noise)
        if not 0 < conform < 0.02:
            raise ValueError(f"VaseWiping: conform must be in (0, 0.02) m, got {conform!r}")
        self.conform = float(conform)
        kwargs.setdefault("reconfiguration_freq", 1)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # -- scene ---------------------------------------------------------------------------------
    def _load_scene(self, options: dict):
        self.build_table()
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
        sponge = build_box_tool(
            self.scene, [((SPONGE_HALF[0], 0.0, 0.0), SPONGE_HALF)], mass=SPONGE_MASS,
            name="sponge", color=(0.95, 0.85, 0.3, 1.0), friction=SPONGE_FRICTION)
        links = self.agent.robot.links_map
        seat = _seat_pose(palm.origin, palm.normal, palm.u_axis)
        self.sponge = HeldTool(self.scene, sponge, links[palm.link_name],
                               links["right_hand_wrist_link"], pose_in_link=seat, axis=palm.normal,
                               travel=0.004, stiffness=400.0, preload=1.0)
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
            _add_convex(builder, _frustum(1.0, self.taper, length), mat, scale=(r, 1.0, r))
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
        out, r0 = [], NOMINAL["radius"]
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
        self.reset_robot(env_idx)
        self.sponge.seat()
        self.marks.reset()
        for (p, n), actor in zip(self.mark_points, self.mark_actors, strict=True):
            actor.set_pose(_mark_pose(p, n))
        self.filter = ForceFilter(alpha=0.5)
        self.press_force, self.broken, self._step, self.violations = 0.0, False, 0, 0
        self.removed_now, self.violating = 0, False
        self._vase_body = self.vase._objs[0].find_component_by_type(
            sapien.physx.PhysxRigidBodyComponent)
        self.reset_tactile(options)

    def on_control_step(self) -> None:
        """The marks' events from this control step's sponge <-> vase contacts."""
        load = body_load(self.step_contacts(), self._vase_body, inv_dt=self.sim_freq,
                         only=(self.sponge.tool_body,))
        force = self.filter.update(load.total)
        self.press_force = force
        wiped = self._under_sponge() if len(load) else np.zeros((0, 3))
        done = self.marks.update(wiped, force=force, step=self._step).tolist()
        for i in done:
            self.mark_actors[i].set_pose(_HIDDEN)
        self.removed_now, self.violating = len(done), force > self.force_band[1]
        if self.violating:
            self.violations += 1
            self.marks.events.append({"step": self._step, "kind": "band_violation",
                                      "index": -1, "force": force})
        if force > self.break_force and not self.broken:
            self.broken = True
            self.marks.events.append({"step": self._step, "kind": "break", "index": -1,
                                      "force": force})
        self._step += 1

    def _under_sponge(self) -> np.ndarray:
        """``[K, 3]`` the marks the sponge's face covers: inside its footprint and within
        ``conform`` of its face (a real sponge conforms to the surface over a few millimetres;
        the rigid stand-in touches the vase along a line, at a few points)."""
        pose = self.sponge.tool_body.entity_pose
        rot = pose.to_transformation_matrix()[:3, :3]
        local = (self.marks.points - np.asarray(pose.p)) @ rot  # [M, 3] in the sponge frame
        hx, hy, hz = SPONGE_HALF
        depth = local[:, 0] - 2.0 * hx  # > 0: beyond the face
        inside = (np.abs(local[:, 1]) <= hy) & (np.abs(local[:, 2]) <= hz)
        return self.marks.points[inside & (np.abs(depth) <= self.conform)]

    # -- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        nominal_top = 2.0 * NOMINAL["radius"]
        values = dict(
            success=(self.marks.all_removed and not self.broken, torch.bool),
            fail=(self.broken, torch.bool), broken=(self.broken, torch.bool),
            share_removed=(self.marks.share_removed, torch.float32),
            removed_count=(int(self.marks.removed.sum()), torch.int64),
            violations=(self.violations, torch.int64),
            mark_violations=(self.marks.violations, torch.int64),
            removed_now=(self.removed_now, torch.int64),
            band_violation=(self.violating, torch.bool),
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


def _add_convex(builder, verts: np.ndarray, mat, *, scale) -> None:
    """A convex collision and visual from vertices, scaled by ``scale`` ``[3]`` (the mesh is
    written once per shape under the cache)."""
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
    builder.add_convex_collision_from_file(str(path), scale=scale)
    builder.add_visual_from_file(str(path), scale=scale, material=mat)


@register_env("VaseWipingOOD-v1", max_episode_steps=120)
class VaseWipingOODEnv(VaseWipingEnv):
    """VaseWiping-v1's out-of-distribution split: unseen surfaces, a tapered vase (a cone lying
    on its side, its small end's radius 0.85 of its large end's: the top slopes along the wipe)
    and a flat whiteboard, with the same radius range and position noise (the paper: unseen vases
    and a whiteboard)."""

    def __init__(self, *args, shapes=("cone", "board"), **kwargs) -> None:
        super().__init__(*args, shapes=shapes, **kwargs)
