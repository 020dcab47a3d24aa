"""A contact-based tactile sensor for ManiSkill / SAPIEN (CPU physics).

In the style of :mod:`mani_skill.sensors.base_sensor`: a config dataclass and a sensor with
``setup`` / ``capture`` / ``get_obs`` / ``get_params`` / ``get_images``. Each control step the
owning task calls :meth:`ContactTactileSensor.capture` (ttp_rl's tasks do it in
``_after_control_step``); it reads ``scene.px.get_contacts()``, keeps the points that touch one of
the sensor's links and are not speculative (non-zero impulse, separation below a tolerance),
expresses them in each pad's frame and turns them into the gel pads' indentation with
:class:`~ttp_rl.envs.gel_pad.GelPadModel` (visuo-tactile pads; piezoresistive arrays are
:class:`~ttp_rl.envs.cell_array.CellArraySensor`). A task's
:class:`~ttp_rl.envs.sensors.TactileSensors` reads the contacts once per step for all its sensors
and passes them to ``capture``.

Native readings (``get_obs``):

- ``field``: float ``[1, P, H, W]`` indentation (m, gel pads) or pressure (Pa, arrays) per taxel;
- ``force``: float ``[1, P, 3]`` net contact force on each pad's link in the pad frame
  ``(normal, u, v)``; normal > 0 presses into the pad;
- ``num_points``: long ``[1, P]`` contact points read on each pad's sensing area.

The leading 1 is ManiSkill's env batch (CPU physics runs one env per process). The projection
into the unified 351-taxel space is the embodiment's (:mod:`ttp_rl.spaces.tactile`) and happens
in :class:`~ttp_rl.envs.env.ManiSkillTactileEnv`.

The pads' geometry (:class:`TactilePadConfig`, :func:`panda_gel_pads`) lives in
:mod:`ttp_rl.envs.pads` and the per-contact force and taxel-weight helpers in
:mod:`ttp_rl.envs.contact_forces`; both names are re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ttp_rl.envs.vulkan import import_sapien

import_sapien()  # before mani_skill imports sapien

from mani_skill.sensors.base_sensor import BaseSensor, BaseSensorConfig  # noqa: E402

from ttp_rl.envs.contact_forces import (  # noqa: E402
    BoxPatchWeights,
    loaded_points,
    nearest_taxel_weights,
    pads_load_on_body,
    world_to_pad,
)
from ttp_rl.envs.gel_pad import GelPadModel, pad_grid  # noqa: E402
from ttp_rl.envs.pads import TactilePadConfig, pad_shapes, panda_gel_pads  # noqa: E402

__all__ = [
    "TactilePadConfig",
    "ContactTactileSensorConfig",
    "ContactTactileSensor",
    "panda_gel_pads",
]


@dataclass
class ContactTactileSensorConfig(BaseSensorConfig):
    """Configuration of a :class:`ContactTactileSensor` (a ManiSkill ``BaseSensorConfig``).

    Args:
        uid: sensor name.
        pads: the sensing surfaces (:class:`~ttp_rl.envs.pads.TactilePadConfig`), in the order
            of the native ``P`` axis.
        kind: ``"gripper_gel_pad"`` (indentation, :class:`GelPadModel`), the one kind of
            :data:`ttp_rl.spaces.adapter.TACTILE_SENSORS` this sensor models (cell arrays:
            :class:`~ttp_rl.envs.cell_array.CellArraySensor`).
        grid: ``(H, W)`` taxels per pad.
        model_kwargs: extra keyword arguments of the field model (``sigma``, ``max_depth``,
            ``young_modulus``, ``thickness``, ``max_pressure``).
        noise_std: read-out noise as a fraction of the saturation value (0 = noiseless).
        max_separation: points with a larger separation (m) are speculative and ignored.
        min_impulse: points with a smaller impulse norm (N s) are ignored.
        patch_reach: taxels within this distance (m) of a touching box share its load.
        shear_from_dynamics: reconstruct the tangential pad forces from the held body's
            momentum balance (PhysX reports no friction impulses).
        control_dt: time between two captures (s), for the held body's acceleration.
        cache_tol: a pad's patch weights against a box are reused while their relative pose
            moves less than this (m, and rad in the rotation matrix's entries).
        gravity: the scene's gravity (m/s^2).
        seed: seed of the noise generator (reseeded by :meth:`ContactTactileSensor.reset`).
    """

    pads: tuple[TactilePadConfig, ...] = ()
    kind: str = "gripper_gel_pad"
    grid: tuple[int, int] = (16, 12)
    model_kwargs: dict = field(default_factory=dict)
    noise_std: float = 0.0
    max_separation: float = 5.0e-4
    min_impulse: float = 1.0e-9
    patch_reach: float = 1.0e-3
    shear_from_dynamics: bool = True
    control_dt: float = 0.05
    cache_tol: float = 2.0e-5
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind != "gripper_gel_pad":
            raise ValueError(
                f"sensor {self.uid!r}: kind {self.kind!r} must be 'gripper_gel_pad' (cell arrays: "
                "ttp_rl.envs.cell_array.CellArraySensor)"
            )
        if not self.pads:
            raise ValueError(f"sensor {self.uid!r}: needs at least one pad")
        sizes = {p.size for p in self.pads}
        if len(sizes) != 1:
            raise ValueError(f"sensor {self.uid!r}: all pads must share one size, got {sizes}")


class ContactTactileSensor(BaseSensor):
    """Tactile readings from SAPIEN contacts on an articulation's links.

    Args:
        config: the sensor configuration.
        scene: the ManiSkill scene (``ManiSkillScene``, CPU physics, one sub-scene).
        articulation: the ManiSkill articulation that carries the pads (e.g. ``agent.robot``).

    Besides :meth:`get_obs`, the last capture's per-step views (no copies, for the env and
    the task): ``field`` / ``field_np`` (the field, tensor / its numpy memory), ``force`` /
    ``force_rows`` (``[1, P, 3]`` / ``[P, 3]``), ``normal_force`` (``P`` Python floats, the
    float32 values) and ``force_finite``.
    """

    def __init__(self, config: ContactTactileSensorConfig, scene, articulation) -> None:
        super().__init__(config)
        self.scene = scene
        self.articulation = articulation
        pads = config.pads
        size = pads[0].size
        kwargs = dict(size=size, grid=config.grid, noise_std=config.noise_std)
        kwargs.update(config.model_kwargs)
        self.model = GelPadModel(**kwargs)
        self._frames = np.stack(
            [
                np.stack(
                    [
                        np.asarray(p.normal, np.float64),
                        np.asarray(p.u_axis, np.float64),
                        np.cross(p.normal, p.u_axis),
                    ]
                )
                for p in pads
            ]
        )  # [P, 3 (n, u, v), 3]
        self._origins = np.asarray([p.origin for p in pads], np.float64)  # [P, 3]
        self._uv = pad_grid(size, config.grid).numpy()  # [HW, 2]
        self._taxels = self._origins[:, None] + np.einsum(
            "kc,pcj->pkj", self._uv, self._frames[:, 1:]
        )  # [P, HW, 3] taxel centres in the link frames
        self._axes = [tuple(map(tuple, f.tolist())) for f in self._frames]  # per pad (n, u, v)
        self._box_weights = BoxPatchWeights(self._taxels, config.patch_reach, config.cache_tol)
        self._inv_dt = 1.0 / float(scene.timestep)  # impulse (N s) -> force (N) per sim step
        self._min_force = config.min_impulse * self._inv_dt  # (N) a loaded point's least force
        self._field_shape = (1, len(pads), *config.grid)  # the pressure map's shape
        self.generator = torch.Generator().manual_seed(config.seed)
        self.setup()

    def setup(self) -> None:
        """Find the pads' link components (called at construction / scene reconfiguration)."""
        self._components, self._pad_of, self._keep = pad_shapes(
            self.uid, self.articulation, self.config.pads)
        self._box_weights.forget_shapes()
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Zero the readings and reseed the noise (``seed`` defaults to the config's)."""
        self.generator.manual_seed(self.config.seed if seed is None else int(seed))
        p = len(self.config.pads)
        self.field_np = np.zeros(self._field_shape, np.float32)  # [1, P, H, W]
        self._field = torch.from_numpy(self.field_np)  # sharing memory
        self._force = torch.zeros(1, p, 3)
        self.force_rows = self._force[0]  # [P, 3]
        self.normal_force = [0.0] * p  # the pads' normal forces (N) as Python floats
        self.force_finite = True  # whether the net forces are finite
        self._counts, self._num_points = [0] * p, None  # the tensor is made on demand
        self._prev_vel: dict[int, tuple[object, tuple]] = {}  # id(body) -> (body, vel (3 floats))
        self._box_weights.clear()
        self.contacts = []
        self.rest_contacts = []

    # -- reading -------------------------------------------------------------------------------
    def _pressure(self, contacts) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """Contact pressure maps ``[1, P, H, W]`` (Pa, float32), net forces ``[P, 3]`` (pad
        frame, N, float32; normal > 0 when pressing) and point counts (``P`` ints) from the
        current contacts.

        One pass over the contacts sorts them into those on a pad and the rest; each pad contact's
        loaded points are summed into its force, which is resolved in the frames of the pads it
        touches and spread over their taxels (:class:`BoxPatchWeights`).
        """
        pressure = np.zeros(self._field_shape, np.float32)  # the field model's input
        p = len(self._axes)
        net = [[0.0, 0.0, 0.0] for _ in range(p)]  # per pad (n, u, v): on the pad
        counts = [0] * p
        self.contacts = contacts  # the last read contacts, for the task's own metrics
        self.rest_contacts = rest = []  # those of them not on a pad
        pad_of, inv_dt = self._pad_of, self._inv_dt
        max_sep, min_force = self.config.max_separation, self._min_force
        axes, qs = self._axes, None  # qs: the pads' link quaternions, read at the first load
        # (contact, side of the pad, the other shape, pad, press (N), loaded points)
        active: list[tuple[object, int, object, int, float, list]] = []
        for contact in contacts:
            s0, s1 = contact.shapes
            hit = pad_of.get(id(s0))
            if hit is not None:
                side, other, sign = 0, s1, inv_dt
            else:
                hit = pad_of.get(id(s1))
                if hit is None:
                    rest.append(contact)
                    continue
                side, other, sign = 1, s0, -inv_dt
            loaded, force = loaded_points(contact.points, sign, max_sep, min_force)
            if not loaded:
                continue  # speculative points only: no force
            if qs is None:
                self._read_link_poses()
                qs = self._link_q
            for i in hit:
                fn, fu, fv = world_to_pad(qs[i], axes[i], force)
                acc = net[i]
                acc[0], acc[1], acc[2] = acc[0] + fn, acc[1] + fu, acc[2] + fv
                if fn < 0:  # the object pushes into the pad with -fn > 0
                    active.append((contact, side, other, i, -fn, loaded))
        if active:
            flat = pressure.reshape(p, -1)  # [P, H*W], a view
            held: dict[int, tuple[object, list[tuple[int, float]]]] = {}
            bodies = [a[0].bodies[1 - a[1]] for a in active]
            weights = self._box_weights(
                [a[3] for a in active],
                [(a[2], b) for a, b in zip(active, bodies)],
                self._link_poses,
            )
            scale = self.model.cell_area
            for (_, _, _, i, press, loaded), body, wt in zip(active, bodies, weights, strict=True):
                w, total = (None, 0.0) if wt is None else wt
                if total == 0.0:  # not a box, or no taxel within reach: the points
                    w = self._point_weights(i, loaded)
                    total = float(w.sum())
                    if total <= 0:
                        continue
                if counts[i]:
                    flat[i] += w * (press / (total * scale))
                else:  # the pad's first load: written in place (= 0 + it)
                    np.multiply(w, press / (total * scale), out=flat[i])
                counts[i] += len(loaded)
                entry = held.get(id(body))
                if entry is None:
                    held[id(body)] = (body, [(i, press)])
                else:
                    entry[1].append((i, press))
            if held and self.config.shear_from_dynamics:
                self._reconstruct_shear(rest, held, net, inv_dt)
        # normal component > 0 when pressing (negated before the exact float32 rounding)
        net_out = np.array([(-fn, fu, fv) for fn, fu, fv in net], np.float32)  # [P, 3]
        return pressure, net_out, counts

    def _reconstruct_shear(self, rest, held, net: list, inv_dt: float) -> None:
        """Replace the pads' tangential forces by the held bodies' momentum balance.

        PhysX contact reports carry normal impulses only (no friction), so the load a grasp
        carries tangentially (e.g. a plug jammed against a socket) is invisible in them. For
        each dynamic body on the pads: ``F_pads = m a - m g - F_other`` (``F_other``: the forces
        of its contacts in ``rest``, those not on a pad), split between its contacts on the pads
        in proportion to their normal forces. A pad's tangential force is the sum of its shares,
        over its contacts and over the bodies it holds. Python floats throughout (3-vectors).
        """
        cfg = self.config
        max_sep, dt, prev_vel = cfg.max_separation, cfg.control_dt, self._prev_vel
        qs, axes = self._link_q, self._axes
        shear: dict[int, list[float]] = {}  # pad -> its (u, v) force from the held bodies
        for key, (body, pads) in held.items():
            load = pads_load_on_body(body, key, rest, prev_vel, max_sep, inv_dt, dt, cfg.gravity)
            if load is None:
                continue  # static / kinematic bodies: their load is not a grasp's
            bx, by, bz = load  # what the pads exert on the body
            total = 0.0
            for _, press in pads:
                total += press
            for i, press in pads:
                s = press / total
                _, fu, fv = world_to_pad(qs[i], axes[i], (-bx * s, -by * s, -bz * s))
                acc = shear.get(i)
                if acc is None:
                    shear[i] = [fu, fv]
                else:
                    acc[0], acc[1] = acc[0] + fu, acc[1] + fv
        for i, (fu, fv) in shear.items():
            net[i][1], net[i][2] = fu, fv

    def _point_weights(self, i: int, loaded: list) -> np.ndarray:
        """Normal force of each loaded point of one contact on pad ``i``'s nearest taxel
        ``[H*W]`` (:func:`nearest_taxel_weights`; ``loaded``: the contact's loaded points)."""
        mat = self._link_poses[i].to_transformation_matrix()  # [4, 4] link -> world
        tol = self.config.pads[i].thickness_tol
        return nearest_taxel_weights(mat, self._frames[i], self._origins[i], self._uv, loaded, tol)

    def _read_link_poses(self) -> list:
        """Read (and cache) the pads' link poses and their ``(w, x, y, z)`` quaternions."""
        self._link_poses = [comp.entity_pose for comp in self._components]
        self._link_q = [pose.q.tolist() for pose in self._link_poses]
        return self._link_poses

    def capture(self, contacts=None) -> None:
        """Read one step's contacts (``scene.px.get_contacts()`` if not given) into native
        readings (once per control step)."""
        if contacts is None:
            contacts = self.scene.px.get_contacts()
        pressure, net, counts = self._pressure(contacts)
        if self.config.noise_std > 0 or any(counts):
            # [1, P, H, W]; the pressure map is >= 0: box weights and pad presses are
            field = self.model.read_numpy(pressure, self.generator, nonnegative=True)
        else:
            field = np.zeros(self._field_shape, np.float32)  # no load, no noise: exactly zero
        self._field, self.field_np = torch.from_numpy(field), field  # sharing memory
        self._force = torch.from_numpy(net[None])  # [1, P, 3]
        self.force_rows = torch.from_numpy(net)  # [P, 3], = force[0]
        rows = net.tolist()  # the same values as Python floats
        self.normal_force = [row[0] for row in rows]
        self.force_finite = math.isfinite(sum(map(sum, rows)))  # NaN / inf propagate
        self._counts, self._num_points = counts, None  # the tensor is made on demand

    def get_obs(self, **kwargs) -> dict[str, torch.Tensor]:
        """The last captured readings: ``field [1, P, H, W]``, ``force [1, P, 3]``,
        ``num_points [1, P]``."""
        if self._num_points is None:
            self._num_points = torch.from_numpy(np.array([self._counts], np.int64))  # [1, P]
        return {"field": self._field, "force": self._force, "num_points": self._num_points}

    @property
    def saturation(self) -> float:
        """The reading's upper bound (the gel's ``max_depth``, m)."""
        return self.model.saturation

    @property
    def field(self) -> torch.Tensor:
        """The last captured field ``[1, P, H, W]`` (``get_obs()["field"]``; its memory is
        ``field_np``'s)."""
        return self._field

    @property
    def force(self) -> torch.Tensor:
        """The last captured net forces ``[1, P, 3]`` (``get_obs()["force"]``)."""
        return self._force

    def get_params(self) -> dict[str, torch.Tensor]:
        """Static parameters: the pads' grid cell centres ``[H*W, 2]`` and the saturation value."""
        return {
            "cell_centers": self.model.centers.clone(),
            "saturation": torch.tensor(self.model.saturation),
        }

    def get_images(self) -> torch.Tensor:
        """The fields as a grey-scale uint8 image ``[1, H, P*W, 3]`` (pads side by side)."""
        f = (self._field / self.model.saturation).clamp(0, 1)  # [1, P, H, W]
        img = (f.permute(0, 2, 1, 3).reshape(1, f.shape[2], -1) * 255).to(torch.uint8)
        return img[..., None].expand(*img.shape, 3)
