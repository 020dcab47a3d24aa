"""The Peeling tasks' shared part: a fixed vegetable, its skin patches, the blade's drag.

Port of the paper's Peeling task ("peel the vegetable with a peeler"; metric: cm of skin peeled;
OOD: carrots, cucumbers) to rigid-body SAPIEN, which has no soft bodies. :class:`PeelingScene`
is mixed into a task (before ``TactileTask``) that holds a peeler in its hand
(:mod:`ttp_rl.envs.tasks.peeling_gripper`); it builds

- **the vegetable**: a kinematic capsule lying along the world x axis, its middle at
  ``vegetable_position`` (radius ``R`` and the cylindrical part's length ``L`` drawn per
  episode; its axis up to ``axis_offset`` off nominal along the skin's middle normal, the depth
  the blade must find), its flesh a pale capsule just inside the skin;
- **the skin**: a ``(theta, z)`` grid of patches on the cylinder's side the peeler works
  (:func:`~ttp_rl.envs.surface_marks.cylinder_grid`, ``theta`` from +y towards +z,
  ``skin_grid`` columns over ``skin_theta``: the gripper's +y side by default, the top for a
  palm-down hand; ``n_z`` rows over ``L``), one visual box each; a
  :class:`~ttp_rl.envs.surface_marks.SurfaceMarks` decides when a patch comes off: the blade's
  loaded contact point within ``touch_radius`` of it, the blade's total normal force on the
  vegetable in ``force_band`` and its tangential speed (its displacement over the control step,
  in the surface's plane) at least ``min_speed``. A peeled patch
  takes the flesh's colour. A force above the band is a violation (an event); above
  ``gouge_force`` the blade has cut into the flesh: the episode fails;
- **the skin's resistance**: while the blade presses, each simulation substep applies to the
  peeler, at the contact, a drag ``skin_drag * F_n`` against its tangential motion (F_n the
  last control step's blade force); the blade itself slides on the vegetable nearly without
  friction (``blade_friction``), so the drag is the skin's.

**Metric.** ``peeled_cm``: the summed length along the vegetable's axis of the peeled patches,
over all columns (each patch is ``L / n_z`` long): the length of skin strips the peeler took
off, in cm. ``peeled_share``: the share of the grid's patches peeled. ``violations``: control
steps with the blade's force above the band on a patch.
"""

from __future__ import annotations

import math

from ttp_rl.envs.vulkan import import_sapien

sapien = import_sapien()

import numpy as np  # noqa: E402
import torch  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402

from ttp_rl.envs.contact_events import pair_load, tangential_speed  # noqa: E402
from ttp_rl.envs.peeling_geometry import SKIN_THETA, VEGETABLE_AXIS, VEGETABLE_X  # noqa: E402
from ttp_rl.envs.surface_marks import SurfaceMarks, cylinder_grid  # noqa: E402

__all__ = ["PeelingScene"]

_SKIN_RGBA = (0.85, 0.45, 0.12, 1.0)  # a carrot's
_FLESH_RGBA = (0.98, 0.82, 0.55, 1.0)


def _range(name: str, value, low: float = 0.0) -> tuple[float, float]:
    lo, hi = (float(v) for v in value)
    if not low <= lo <= hi:
        raise ValueError(f"Peeling: {name} must be a range {low} <= low <= high, got {value!r}")
    return lo, hi


class PeelingScene:
    """Mixin of the Peeling tasks (before ``TactileTask``): the vegetable, its skin, the drag.

    The task calls :meth:`build_vegetable` in ``_load_scene``, :meth:`reset_skin` in
    ``_initialize_episode`` and gives the peeler's blade body as ``self._blade_body`` (its PhysX
    component). Keyword arguments: see :mod:`ttp_rl.envs.tasks.peeling` and the tasks.

    Keyword Args:
        radius: range of the vegetable's radius ``R`` (m), drawn per episode.
        length: range of its skin's length ``L`` along the axis (m), drawn per episode.
        axis_offset: half-range of its axis's offset from nominal (m) along the normal of the
            skin's middle column (``column_normal(mean(skin_theta))``: y for the default span),
            drawn per episode (the depth the blade must find).
        skin_theta: ``(low, high)`` the skin grid's angular span (rad, from +y towards +z).
        vegetable_position: ``(x, y, z)`` its middle's nominal position (world, m).
        force_band: ``(low, high)`` blade normal force (N) that peels a patch.
        min_speed: the blade's least tangential speed (m/s) for a patch to come off.
        gouge_force: a blade force above this (N) cuts the flesh: the episode fails.
        skin_drag: drag on the peeler per newton of blade force while it presses (N/N).
        blade_friction: friction coefficient of the blade on the vegetable.
        skin_grid: ``(n_theta, n_z)`` patches over ``skin_theta`` and over ``L``.
        touch_radius: a contact point within this distance (m) of a patch touches it.
        camera_eye, camera_target: the base camera's position and look-at point (world, m).
        camera_fov: its vertical field of view (rad).
    """

    def __init__(self, *args, radius=(0.020, 0.024), length=(0.11, 0.13), axis_offset=0.015,
                 force_band=(1.5, 3.5), min_speed=0.02, gouge_force=6.0, skin_drag=0.5,
                 blade_friction=0.05, skin_grid=(3, 20), touch_radius=0.004,
                 skin_theta=SKIN_THETA, vegetable_position=(VEGETABLE_X, *VEGETABLE_AXIS),
                 camera_eye=(0.35, 0.45, 0.45), camera_target=(0.0, 0.0, 0.12),
                 camera_fov=math.pi / 2, **kwargs) -> None:
        self.radius_range = _range("radius", radius, 1e-3)
        self.length_range = _range("length", length, 1e-2)
        self.axis_offset = float(axis_offset)
        if not 0.0 <= self.axis_offset <= 0.02:
            raise ValueError(f"Peeling: axis_offset must be in [0, 0.02] m, got {axis_offset!r}")
        self.force_band = _range("force_band", force_band)
        if self.force_band[0] == self.force_band[1]:
            raise ValueError(f"Peeling: force_band must have low < high, got {force_band!r}")
        self.gouge_force = float(gouge_force)
        if not self.gouge_force > self.force_band[1]:
            raise ValueError(f"Peeling: gouge_force must exceed force_band's high "
                             f"{self.force_band[1]}, got {gouge_force!r}")
        self.min_speed, self.skin_drag = float(min_speed), float(skin_drag)
        self.blade_friction, self.touch_radius = float(blade_friction), float(touch_radius)
        for name, v in (("min_speed", self.min_speed), ("skin_drag", self.skin_drag),
                        ("blade_friction", self.blade_friction)):
            if not v >= 0:
                raise ValueError(f"Peeling: {name} must be >= 0, got {v!r}")
        if not self.touch_radius > 0:
            raise ValueError(f"Peeling: touch_radius must be > 0 m, got {touch_radius!r}")
        self.skin_grid = tuple(int(n) for n in skin_grid)
        if len(self.skin_grid) != 2 or min(self.skin_grid) < 1:
            raise ValueError(f"Peeling: skin_grid must be (n_theta, n_z) >= 1, got {skin_grid!r}")
        self.skin_theta = tuple(float(t) for t in skin_theta)
        if len(self.skin_theta) != 2 or not -math.pi <= self.skin_theta[0] <= \
                self.skin_theta[1] <= math.pi:
            raise ValueError(f"Peeling: skin_theta must be (low, high) within [-pi, pi] rad, got "
                             f"{skin_theta!r}")
        self.vegetable_position = tuple(float(v) for v in vegetable_position)
        if len(self.vegetable_position) != 3 or not all(map(math.isfinite,
                                                             self.vegetable_position)):
            raise ValueError(f"Peeling: vegetable_position must be 3 finite coordinates (m), "
                             f"got {vegetable_position!r}")
        self.camera_eye, self.camera_target = tuple(camera_eye), tuple(camera_target)
        self.camera_fov = float(camera_fov)
        if not 0 < self.camera_fov < math.pi:
            raise ValueError(f"Peeling: camera_fov must be in (0, pi) rad, got {camera_fov!r}")
        kwargs.setdefault("reconfiguration_freq", 1)  # the vegetable is drawn with the scene
        super().__init__(*args, **kwargs)

    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(eye=list(self.camera_eye), target=list(self.camera_target))
        return [CameraConfig("base_camera", pose=pose, width=128, height=128,
                             fov=self.camera_fov, near=0.01, far=100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([0.5, 0.6, 0.5], [0.0, 0.0, 0.12])
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1, near=0.01,
                            far=100)

    # -- scene ---------------------------------------------------------------------------------
    def build_vegetable(self) -> None:
        """Draw this episode's vegetable and build it with its skin (in ``_load_scene``)."""
        rng = self._batched_episode_rng[0]
        self.veg_radius = float(rng.uniform(*self.radius_range))
        self.veg_length = float(rng.uniform(*self.length_range))
        self.veg_shift = float(rng.uniform(-self.axis_offset, self.axis_offset))
        r, half = self.veg_radius, self.veg_length / 2
        builder = self.scene.create_actor_builder()
        blade_mat = sapien.physx.PhysxMaterial(self.blade_friction, self.blade_friction, 0.0)
        builder.add_capsule_collision(radius=r, half_length=half, material=blade_mat)
        flesh = sapien.render.RenderMaterial(base_color=list(_FLESH_RGBA))
        builder.add_capsule_visual(radius=r - 5e-4, half_length=half, material=flesh)
        n_theta, n_z = self.skin_grid
        t0, t1 = self.skin_theta
        grid = cylinder_grid(r, self.veg_length, n_theta, n_z, theta_range=self.skin_theta)
        self.patch_points = grid[:, [2, 0, 1]]  # [M, 3]: the axis along the actor's x
        theta = np.arctan2(grid[:, 1], grid[:, 0])  # [M]
        arc = r * (t1 - t0) / max(n_theta - 1, 1)
        self._patch_materials = []
        for p, t in zip(self.patch_points.tolist(), theta.tolist(), strict=True):
            mat = sapien.render.RenderMaterial(base_color=list(_SKIN_RGBA))
            q = [math.cos(t / 2), math.sin(t / 2), 0.0, 0.0]  # local y -> the patch's normal
            builder.add_box_visual(sapien.Pose(p=p, q=q), [self.veg_length / n_z / 2 * 0.95,
                                                          4e-4, arc / 2 * 0.95], material=mat)
            self._patch_materials.append(mat)
        mid = 0.5 * (t0 + t1)  # the shift along the middle column's normal
        x, y, z = self.vegetable_position
        builder.initial_pose = sapien.Pose(p=[x, y + self.veg_shift * math.cos(mid),
                                              z + self.veg_shift * math.sin(mid)])
        self.vegetable = builder.build_kinematic(name="vegetable")
        self._veg_body = self.vegetable._objs[0].find_component_by_type(
            sapien.physx.PhysxRigidBaseComponent)
        self._veg_inv = self._veg_body.entity_pose.inv()  # world -> vegetable (it never moves)
        self.skin = SurfaceMarks(self.patch_points, radius=self.touch_radius,
                                 force_band=self.force_band, min_speed=self.min_speed,
                                 name="patch")

    def reset_skin(self) -> None:
        """Every patch back on, no events, no drag (in ``_initialize_episode``)."""
        self.skin.reset()
        for mat in self._patch_materials:
            mat.base_color = list(_SKIN_RGBA)
        self.blade_force, self.blade_speed, self.peak_force = 0.0, 0.0, 0.0
        self.peeled_now, self.violation_now, self.gouged = 0, False, False
        self._drag_at: tuple | None = None  # (point [3], normal [3], F_n) of the last press
        self._last_origin = None  # the peeler's origin at the last control step
        self._step = 0

    # -- per step ------------------------------------------------------------------------------
    def on_control_step(self) -> None:
        """The blade's load on the vegetable this step, and the patches it peels."""
        load = pair_load(self.step_contacts(), self._veg_body, self._blade_body,
                         inv_dt=self.sim_freq)
        force = load.total
        speed = 0.0
        body = self._blade_body
        now = np.asarray(body.entity_pose.p, np.float64)  # the peeler's origin (world)
        if len(load):
            # the blade's mean velocity over this control step (its displacement: the last
            # substep's velocity carries the solver's jitter under a press, ~3 cm/s held still),
            # in the plane of the (fixed) vegetable's surface
            at = load.points.mean(0)
            normal = load.normals.mean(0)
            normal /= max(np.linalg.norm(normal), 1e-12)
            if self._last_origin is not None:
                speed = tangential_speed((now - self._last_origin) * self.control_freq, normal)
            local = (self._veg_inv.to_transformation_matrix()[:3, :3] @ load.points.T).T + \
                self._veg_inv.p  # [N, 3] in the vegetable's frame
            self._drag_at = (at, normal, force)
        else:
            local = np.zeros((0, 3))
            self._drag_at = None
        before = self.skin.violations
        done = self.skin.update(local, force=force, speed=speed, step=self._step)
        for i in done.tolist():
            self._patch_materials[i].base_color = list(_FLESH_RGBA)
        self._last_origin = now
        self.blade_force, self.blade_speed = force, speed
        self.peak_force = max(self.peak_force, force)
        self.peeled_now, self.violation_now = len(done), self.skin.violations > before
        self.gouged = self.gouged or force > self.gouge_force
        self._step += 1

    def _before_simulation_step(self):
        super()._before_simulation_step()
        if self._drag_at is None or self.skin_drag == 0.0:
            return
        at, normal, force = self._drag_at
        body = self._blade_body
        vel = np.asarray(body.linear_velocity)
        tangential = vel - (vel @ normal) * normal
        norm = float(np.linalg.norm(tangential))
        if norm > 1e-4:  # against the blade's sliding, at the contact
            body.add_force_at_point((-self.skin_drag * force / norm * tangential).astype(np.float32),
                                   np.asarray(at, np.float32))

    # -- metrics -------------------------------------------------------------------------------
    def skin_info(self) -> dict[str, tuple]:
        """The Peeling metrics and events: name -> (value, dtype)."""
        n_theta, n_z = self.skin_grid
        peeled = int(self.skin.removed.sum())
        cm = peeled * self.veg_length / n_z * 100.0
        return dict(
            peeled_cm=(cm, torch.float32), peeled_share=(self.skin.share_removed, torch.float32),
            violations=(float(self.skin.violations), torch.float32),
            peeled_now=(self.peeled_now, torch.int32),
            violation_now=(self.violation_now, torch.bool),
            blade_force=(self.blade_force, torch.float32),
            peak_blade_force=(self.peak_force, torch.float32),
            blade_speed=(self.blade_speed, torch.float32), gouged=(self.gouged, torch.bool),
            vegetable_radius=(self.veg_radius, torch.float32),
            vegetable_shift=(self.veg_shift, torch.float32),
        )
